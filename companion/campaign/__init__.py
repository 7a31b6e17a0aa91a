"""Evaluation campaigns (`sm2p campaign`): the paper's Tables 1-5 from many runs, on one machine or a
Dask cluster.

    config.py    the campaign's settings, its run keys and the configuration a folder is bound to
    store.py     DIR/runs.jsonl: one line per finished run, appended atomically, read back on resume
    flights.py   one run on a worker: the closed loop of `sm2p plan` (--via model) or `sm2p fly` (--via mavlink)
    runner.py    Dask distributed: a LocalCluster or a running scheduler, progress, lost workers retried
    stats.py     95 % intervals: Wilson for rates, Student's t (bootstrap on request) for means
    paper.py     the paper's figures (Tables 1-5)
    tables.py    Tables 1-5 and the failure analysis, Markdown and CSV
    pictures.py  PNG pictures: success against budget, steps, failure causes, tracks over the map
    cli.py       `sm2p campaign` and `sm2p bench campaign`
"""
