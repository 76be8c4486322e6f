"""Sweeps on Ray: every training run of a grid, then the evaluation, as Ray tasks.

    python -m cc_rl.experiments.sweep configs/sweeps/comparison.yaml                  # an embedded local Ray
    python -m cc_rl.experiments.sweep configs/sweeps/comparison.yaml --address auto   # the Ray cluster of this machine
    python -m cc_rl.experiments.sweep SPEC.yaml --address 10.0.0.1:6379 --root /shared/runs   # any Ray cluster
    python -m cc_rl.experiments.sweep configs/sweeps/ppo-search.yaml --optimize       # Optuna search (section optimize:)

Needs the ``sweep`` extra (``pip install -c constraints.txt -e .[sweep]``: Ray and Optuna).

**The spec** (one YAML file, ``configs/sweeps/*.yaml``):

``root``
    the results root (``--root`` overrides it); relative paths are relative to the working directory.
``defaults``
    run keys (below) shared by every group.
``groups``
    a list; each entry is run keys over ``defaults``, plus ``name`` (the sub-folder of the root; may use
    ``{algo}``, ``{base}``, ``{scenario}``, ...) and optionally ``grid``: a mapping of run keys to lists,
    whose cartesian product makes one configuration each.
``evaluation`` (optional)
    ``scenarios`` (list, default ``[random]``), ``episodes`` (default 100), ``baselines`` (planner
    names evaluated beside the models, default ``[tuned]``), ``model`` (``best``: the
    validation-selected ``best_model.zip``, default; or ``final``), ``cpus`` (default 1), ``args``
    (more ``evaluate.py`` arguments). One ``evaluate.py`` run over every model of the grid, written to
    ``<root>/evaluation-<spec>/`` (a spec's own files carry its name, so specs may share a root).
``optimize`` (optional; used with ``--optimize``)
    ``run`` (run keys of the configuration searched, over ``defaults``; one seed: ``seed``),
    ``params`` (name -> ``{low, high[, log][, type: int]}`` or ``{choices: [...]}``), ``n_trials``,
    ``sampler_seed``, ``pruner`` (MedianPruner's ``n_startup_trials``, ``n_warmup_steps``).

**Run keys** are train.py's flags: ``algo``, ``scenario``, ``base`` (the base planner of the residual
env), ``residual`` (bool), ``residual_scale``, ``steps``, ``n_envs``, ``seeds`` (list), ``eval_freq``,
``eval_episodes``, ``save_freq`` (default: ``eval_freq``), ``keep_checkpoints``, ``hyperparams``
(mapping, train.py's ``-params``), ``env_kwargs`` (mapping), ``cost_limit``, ``conf_file``, and
``cpus`` (CPUs a run reserves on the cluster, default 1).

``algo: dagger`` runs :mod:`cc_rl.experiments.dagger` (``train.py --algo dagger``) instead: its options are the
mapping ``dagger`` (``DAggerConfig`` field names: ``teacher``, ``iterations``, ``episodes``, ``n_envs``,
``history``, ``recurrent``, ``net_arch``, ``validation_episodes``, ...); of the other run keys only
``scenario``, ``seeds`` and ``cpus`` apply (the student is direct; its length is ``iterations``, and a
finished run asked for more iterations is continued). A DAgger group that sets a train.py key itself
(``steps``, ``hyperparams``, ...) is refused; those in ``defaults`` do not reach it. Its folder is cc_rl.experiments.dagger's,
``<root>/<name>/dagger/<scenario>_direct[_history<K>][_lstm]_seed<k>/``. ``configs/sweeps/dagger.yaml``
holds the published students.

Each run is ``cc_rl.experiments.train.main`` (the code path of ``train.py``) in a Ray worker process of its own,
writing ``<root>/<name>/<algo>/<scenario>_<residual|direct>_seed<k>/`` (the layout of train.py and
``cc_rl.experiments.learnability``) and its log beside it (``train_seed<k>.log``). A finished run
(``final_model.zip``) is skipped, unless the spec now asks more ``steps`` than it was trained for: it
is then continued from its newest checkpoint to the new length (the same model, its replay buffer and
its validation history; shown as ``extend`` by ``--dry-run``). An interrupted run resumes from its newest checkpoint (decided when
its task starts, so a Ray retry resumes too; a folder left before the first checkpoint is moved aside
as ``<run>.abandoned-<n>`` and the run starts afresh); a run whose
worker dies is reported, the others go on, and the same command resumes it. ``<root>/sweep-<spec>.json``
(written atomically after each run) records every run's status, node, wall time and exit code.

A Ray cluster must see the same ``--root`` on every node (a shared file system) and have cc_rl installed.
"""
