"""The code location of a Kubernetes deployment (deploy/k8s/): the same assets, jobs, schedules and
sensors as orchestration.definitions, with every step of every job that has no executor of its own
run as a Kubernetes Job (`dagster_k8s.k8s_job_executor`). Load it with
`dagster api grpc -m orchestration.k8s` (the user code deployment does)."""

from __future__ import annotations

from dagster_k8s import k8s_job_executor
from dagster_shared.record import copy

from orchestration import definitions

# `copy`, not Definitions.merge: the single-machine default executor (if any) is replaced, not
# combined. (Only one Definitions object may live at module scope: the module, not its `defs`.)
defs = copy(definitions.defs, executor=k8s_job_executor)
