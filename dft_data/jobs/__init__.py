"""The one job layer of the batch commands (flow, hardset, synth, augment, gtdb, simdets).

A command plans its work as :class:`Unit` s (a stable key, the files it writes relative to OUT, a small
picklable payload) and describes the whole run as a :class:`Job` (command, method, options, inputs, OUT,
units, the module-level unit function, how records fold into manifest counts). :func:`run_job` then:

1. reads OUT/manifest.json and applies the rerun rule (:mod:`dft_data.jobs.manifest`): the same command,
   version, options and inputs resume; anything else is a :class:`~dft_data.errors.DftInputError` naming
   the manifest, unless ``overwrite``, which deletes the files the previous manifest lists, those of
   every unit it planned, finished or not (only regular files inside OUT), and starts again;
2. on a resume or an overwrite removes the atomic writer's stale ``.NAME.XXXXXXXX.tmp`` files from the
   folders the job writes to; skips the units whose outputs exist and whose record the manifest holds
   (or ``Job.recount`` rebuilds from the outputs);
3. writes the manifest (``complete: false``; ``pending`` lists the outputs of every unit not finished, so
   from then on the manifest names every file the job may write), runs ``Job.prepare``, then the
   remaining units: here, on a spawned local pool (:mod:`dft_data.jobs.local`: only when the job is big
   enough to gain, workers end with their parent) or on a Dask cluster (:mod:`dft_data.jobs.cluster`);
   the first error cancels the queued units and is raised as the unit raised it;
4. records every unit's result in the manifest (``units: {key: {outputs, record}}``), rewritten every
   few seconds, on error and at the end (``complete: true``), with ``counts`` over the whole job.

Progress goes through a ``progress(done, total)`` callback; the bar itself lives in ``cli/`` (no
``rich`` here).
"""

from dft_data.jobs.local import MIN_POOL_SECONDS, pool_size
from dft_data.jobs.manifest import MANIFEST_NAME, read_manifest
from dft_data.jobs.run import Progress, run_job
from dft_data.jobs.spec import Job, JobResult, Record, Unit

__all__ = [
    "MANIFEST_NAME",
    "MIN_POOL_SECONDS",
    "Job",
    "JobResult",
    "Progress",
    "Record",
    "Unit",
    "pool_size",
    "read_manifest",
    "run_job",
]
