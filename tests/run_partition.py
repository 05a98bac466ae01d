"""Launch one run of an ingest job for one partition on the instance at $DAGSTER_HOME and print
`{"run_id": ..., "success": ...}` as the last line: the distributed tests start runs in their own
processes (as separate launchers would be), each with a timeout and killed if it overstays.

    python tests/run_partition.py in_process|execute_job JOB PARTITION CONFIG_FILE DATA_DIR

`in_process`: the job's steps in this process; `execute_job`: through the job's own executor (Celery),
which needs a job the workers can rebuild from its module.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent


def main(mode: str, job_name: str, partition: str, config_file: str, data_dir: str) -> None:
    from dagster import DagsterInstance, execute_job
    from dagster._core.definitions.reconstruct import ReconstructableRepository

    from orchestration.definitions import defs

    run_config = {"resources": {"openego": {"config": {"config_path": config_file, "data_dir": data_dir}}}}
    with DagsterInstance.get() as instance:
        if mode == "in_process":
            job = defs.resolve_job_def(job_name)
            result = job.execute_in_process(partition_key=partition, instance=instance, run_config=run_config)
        elif mode == "execute_job":
            recon = ReconstructableRepository.for_module(
                "orchestration.definitions", "defs", working_directory=str(REPO)
            ).get_reconstructable_job(job_name)
            result = execute_job(
                recon, instance, run_config=run_config, tags={"dagster/partition": partition}
            )
        else:
            raise SystemExit(f"unknown mode {mode!r}")
    print(json.dumps({"run_id": result.run_id, "success": result.success}))


if __name__ == "__main__":
    main(*sys.argv[1:])
