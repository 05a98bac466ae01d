# One image for the Dagster webserver, daemon, code and the query API.
FROM python:3.11-slim
RUN apt-get update && apt-get install -y --no-install-recommends libgl1 libglib2.0-0 git && rm -rf /var/lib/apt/lists/*
WORKDIR /opt/openego
COPY pyproject.toml README.md ./
COPY schemas schemas
COPY openego_assets openego_assets
COPY orchestration orchestration
COPY training training
COPY api api
COPY sql sql
# CPU torch first, so the resolver does not pull a CUDA build.
RUN pip install --no-cache-dir --index-url https://download.pytorch.org/whl/cpu torch==2.13.0 \
    && pip install --no-cache-dir -e '.[distributed]'
# The hand landmarker model, built as `make setup` builds it (tests/test_dockerfile.py checks the two
# agree): without it CaptainCook4D (and HOI4D without MANO) cannot be ingested. OPENEGO_MODEL_DIR is
# the platform's `model_dir` setting (docs/configuration.md).
ENV OPENEGO_MODEL_DIR=/opt/openego/.cache/models
RUN python -m openego_assets.detection.model --model-dir "$OPENEGO_MODEL_DIR" && test -s "$OPENEGO_MODEL_DIR/hand_landmarker.task"
ENV DAGSTER_HOME=/opt/dagster/home OPENEGO_DATA_DIR=/data
COPY deploy/dagster.yaml deploy/workspace.yaml deploy/celery.yaml /opt/dagster/home/
