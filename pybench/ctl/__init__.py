"""``python -m pybench ctl``: talk to a running controller over LCM.

A subcommand group: ``status`` (``--watch``), ``enable``, ``disable``,
``estop``, ``reset``, ``hold``, ``move`` and ``play`` (:mod:`pybench.ctl.operator`);
``set`` changes named keys of the controller's configuration while it runs
(``config_set_t``, answered with ``config_answer_t``). The programmatic side is :mod:`pybench.ctl.client`.
"""
