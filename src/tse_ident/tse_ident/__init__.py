"""System identification toolbox of the TSE APC project (thesis ch. 4-5, 7).

Plain-Python core, no ROS:

* :mod:`~tse_ident.excitation_design` - RBS, PRBS, steps, stairs; eq. 4.9 and the ts rule.
* :mod:`~tse_ident.excitation_player` - rate-limited playing with safe bands and aborts.
* :mod:`~tse_ident.records` - rosbag2 (MCAP, sqlite3) and CSV readers, one time base.
* :mod:`~tse_ident.preprocess` - transforms (N^(n+1), N^(n-1)), EWMA, resampling, detrend.
* :mod:`~tse_ident.pem` - ARX, ARMAX, OE, Box-Jenkins by the prediction-error method.
* :mod:`~tse_ident.nonparametric` - correlation analysis and spectral analysis.
* :mod:`~tse_ident.validation` - fit (eq. 4.8), one-step fit, residual tests.
* :mod:`~tse_ident.order_search` - delay and order grids ranked by AIC, FPE, fit.
* :mod:`~tse_ident.analysis` - python-control analysis, c2d/d2c with dead times.
* :mod:`~tse_ident.model_export` - tse-model/1 files for the MPC.
* :mod:`~tse_ident.report` - PNG figures and a Markdown page.
* :mod:`~tse_ident.cli` - ``tse-ident`` / ``tse ident``.

ROS adapter: :mod:`~tse_ident.excitation_node` (node ``excitation``).
"""
