"""tse-ident softsensor: the soft sensor identified from a recorded bag of the simulated line."""
import numpy as np
import pytest

from tse_ident import cli
from tse_ident.lab_records import write_quality_bag
from tse_mpc.soft_sensor import load_soft_sensor_file
from tse_sim.lab_samples import LabSampler
from tse_sim.plant import Commands, ExtruderPlant
from tse_sim.profile import load_profile

NAMES = ('die/melt_temperature', 'die/melt_pressure', 'drive/screw_speed', 'feeder/feed_rate')


@pytest.fixture(scope='module')
def training_bag(tmp_path_factory):
    """2 h of the ch. 6 line at 1 Hz: blend, N and F moved by the operator every 15 min, a lab
    container every 5 min (result 2 min later), recorded as the recorder does."""
    plant = ExtruderPlant(load_profile('thesis_ch6',
                                       overrides={'noise': {'drift': {'enabled': False}}}),
                          seed=21)
    lab = LabSampler(interval_s=300.0, delay_s=120.0, rng=np.random.default_rng(21))
    rng = np.random.default_rng(5)
    plant.reset()
    cmd = Commands(139.0, 6.0, 0.5)
    rows, results = {n: ([], []) for n in NAMES}, []
    for i in range(2 * 36000):
        if i % 9000 == 0:
            cmd = Commands(float(rng.uniform(128, 152)), float(rng.uniform(5.2, 6.8)),
                           float(rng.uniform(0.3, 0.7)))
        m = plant.step(cmd)
        lab.step(m.time_s, m.melt_index_g_10min, m.viscosity_pa_s)
        results += [(m.time_s, r) for r in lab.pop_ready(m.time_s)]
        if i % 10 == 0:
            for n, v in zip(NAMES, (m.die_melt_temperature_c, m.die_melt_pressure_psi,
                                    m.screw_speed_rpm, m.feed_rate_kg_h)):
                rows[n][0].append(m.time_s)
                rows[n][1].append(v)
    path = tmp_path_factory.mktemp('softsensor') / 'bag'
    write_quality_bag(path, channels={f'/tse/{n}': v for n, v in rows.items()}, lab=results)
    return path, len(results)


def test_fits_the_soft_sensor_from_a_bag_and_writes_a_file_the_node_reads(training_bag, tmp_path,
                                                                           capsys):
    bag, n_lab = training_bag
    out = tmp_path / 'ss.yaml'
    rc = cli.main(['softsensor', str(bag), '--save', str(out), '--raw-ts', '1.0'])
    cap = capsys.readouterr()
    assert rc == 0, cap.err
    assert f'{n_lab} lab result' in cap.err or 'lab result' in cap.err
    assert 'ln MI:' in cap.out and 'R^2' in cap.out
    model = load_soft_sensor_file(out)
    mi = model.melt_index
    assert model.process_model_name == 'thesis_ch6' and mi.samples >= 10
    # the die pressure carries the material: a higher P_m than the model means a lower MI
    se = np.sqrt(np.diag(mi.covariance))
    assert mi.coefficients[2] < 0.0 and abs(mi.coefficients[2]) > 5 * se[2]
    assert mi.r_squared > 0.9
    assert str(bag) in out.read_text()


def test_a_bag_without_lab_results_is_refused_with_one_line(tmp_path, capsys):
    bag = write_quality_bag(tmp_path / 'nolab', channels={
        f'/tse/{n}': (np.arange(10.0), np.ones(10)) for n in NAMES})
    rc = cli.main(['softsensor', str(bag), '--save', str(tmp_path / 'x.yaml')])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1 and 'lab' in err[0], err
    assert not (tmp_path / 'x.yaml').exists()
