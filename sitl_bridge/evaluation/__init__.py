"""Evaluation: the paper's comparison (Tables 2-4, Figs. 6-12) and Monte Carlo campaigns.

Modules, each owning one thing:

* :mod:`.controllers` -- the controller keys of results.json and runs.csv (``mpc-b12``,
  ``adrc-b12``, ``adrc-best``, ``ddpg-adrc``, ``pid`` ...) and what each sets in a scenario;
* :mod:`.flight` -- one flight as a picklable task and its small outcome (the worker side);
* :mod:`.executors` -- running many flights: in this process, on local worker processes,
  or on Ray; results are keyed by task, so the numbers never depend on the executor;
* :mod:`.search` -- the grid search of the best constant ADRC (b, w_c);
* :mod:`.suite` -- the paper suite (matrix, search, results.json);
* :mod:`.paper` -- the paper's published numbers (Tables 2-4);
* :mod:`.report` -- the suite's report.md (paper numbers beside ours) and figures;
* :mod:`.campaign_spec` -- campaign files, their distributions and each run's seeded draws;
* :mod:`.campaign` -- the scenario of each run, runs.csv, resume, export;
* :mod:`.campaign_search` -- the best constant ADRC on a campaign's runs, paired median changes;
* :mod:`.stats` -- percentiles and paired differences with bootstrap confidence intervals;
* :mod:`.campaign_report` -- the campaign's summary.md, stats.json and plots.

Built on :mod:`sitl_bridge.builders`, :func:`sitl_bridge.loop.run_inprocess` and
:class:`sitl_bridge.results.RunResult`; nothing here imports the CLI.
"""
