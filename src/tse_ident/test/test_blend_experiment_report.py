"""The blend experiment's verdict: is the thesis's selection of controlled variables found?"""
import pytest

from tse_ident.blend_experiment_report import (THESIS_REJECTED, THESIS_SELECTION,
                                               selection_reproduced)

GOOD = list(THESIS_SELECTION) + list(THESIS_REJECTED)


def test_the_thesis_order_with_its_candidates_is_a_reproduction():
    assert selection_reproduced(GOOD, THESIS_SELECTION)


@pytest.mark.parametrize('ranking, candidates, why', [
    (GOOD, THESIS_SELECTION[:2], 'T_m A not a candidate'),
    (GOOD, THESIS_SELECTION + ('drive/torque',), 'torque a candidate'),
    ([GOOD[0], GOOD[3], GOOD[1], GOOD[2], GOOD[4], GOOD[5]], THESIS_SELECTION,
     'torque ranked above T_m die'),
    (GOOD[:5], THESIS_SELECTION, 'an output missing from the ranking'),
])
def test_anything_else_is_not(ranking, candidates, why):
    assert not selection_reproduced(ranking, candidates), why
