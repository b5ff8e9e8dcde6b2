"""Library jobs on a Dask cluster: ``pwt-batch encode`` / ``rd`` / ``compare``.

=====================  ====================================================================
module                 job
=====================  ====================================================================
:mod:`~.jobs`          the batch of one command: inputs checked, outputs named and checked,
                       memory fit, ``--resume``, the tasks run, ``batch.json`` / ``.md``
:mod:`~.cluster`       the client (``--scheduler`` or a ``LocalCluster``), running tasks
                       with progress, worker deaths and a lost scheduler
:mod:`~.tasks`         what a task runs on a worker (the tools' own code paths)
:mod:`~.records`       each output's record: tool, options, input and output hashes
:mod:`~.memory`        a task's peak memory, from the encoder's measured peaks
:mod:`~.report`        the batch table (JSON and Markdown)
:mod:`~.worker`        the local cluster's worker set-up
:mod:`~.single`        one capture distributed by views (``pwt-encode --scheduler``): the
                       per-view stages as tasks, the rate control on the client
:mod:`~.views`         what those tasks run on a worker (a run of views measured and kept)
=====================  ====================================================================

Workers read inputs and write outputs by path: every worker must see the same file
system as the client (the cluster's assumption; no BTF travels over the wire).
``distributed`` is an optional dependency (``pip install 'pwt-mitsuba[batch]'``).
"""
