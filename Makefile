# Quick start: `make demo` then `make test`.
PYTHON ?= $(shell command -v python3.11 || command -v python3)
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed
DATA_DIR ?= data/demo
# The platform's `model_dir` setting (docs/configuration.md): the hand model lives in the checkout
# for `make` and the tests (the code's own default is ~/.cache/openego/models).
export OPENEGO_MODEL_DIR ?= $(CURDIR)/.cache/models

.PHONY: demo test mutation lint bench setup clean compose-check lerobot-env system-deps

$(STAMP): pyproject.toml
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q -e '.[dev]'
	touch $(STAMP)

# MediaPipe's hand_landmarker.task, rebuilt offline from the mediapipe 0.10.21 wheel's tflite models.
HAND_MODEL := $(OPENEGO_MODEL_DIR)/hand_landmarker.task
$(HAND_MODEL): $(STAMP)
	$(PY) -m openego_assets.detection.model --model-dir $(OPENEGO_MODEL_DIR)

# A separate venv with LeRobot's own dataset class (lerobot-dataset 0.4.4), which the export tests
# load our LeRobot exports with. It cannot share our CPU torch: its torchvision (PyPI's, a CUDA
# build) needs PyPI's torch of the same release, so this pip ignores the machine's CPU-only wheel
# folder (--isolated). torchcodec (with Debian's ffmpeg libraries, .ci/system-packages) is the video
# decoder LeRobot uses for our exported MP4s. ~5.6 GB, 3-5 min to build once (docs/exports.md).
LEROBOT_VENV := .cache/lerobot-venv
LEROBOT_STAMP := $(LEROBOT_VENV)/.installed
PIP_CERT := $(if $(wildcard /etc/ssl/certs/ca-certificates.crt),--cert /etc/ssl/certs/ca-certificates.crt)
$(LEROBOT_STAMP):
	rm -rf $(LEROBOT_VENV)
	$(PYTHON) -m venv $(LEROBOT_VENV)
	$(LEROBOT_VENV)/bin/python -m pip install --isolated $(PIP_CERT) --timeout 180 -q \
		lerobot-dataset==0.4.4 torch==2.13.0 torchvision==0.28.0 torchcodec==1.0.0
	touch $@

lerobot-env: $(LEROBOT_STAMP)

setup: $(STAMP) $(HAND_MODEL)

# PostgreSQL, Redis, wrk, chromium + chromedriver: the servers and browser the tests start for real
# (installs the missing ones with apt-get as root; else names them and fails). `.ci/run` runs it.
system-deps:
	.ci/system-packages

demo: setup
	$(VENV)/bin/openego demo --data-dir $(DATA_DIR)

# The export tests load our LeRobot datasets with LeRobot's own class (the venv above); `make demo`
# does not need it.
test: setup $(LEROBOT_STAMP)
	$(VENV)/bin/pytest -n 2 -q tests

# Every mutant in tests/mutation/mutants.py (a swapped joint, a transposed rotation, swapped hands,
# a quaternion read in the other order, a skipped world->camera inversion) must fail its reader's
# tests; runs in scratch copies of the repository, never in the working tree. `--list`, `--only NAME`.
mutation: setup
	$(PY) tests/mutation/run.py --jobs 2

lint: setup
	$(VENV)/bin/ruff check .
	$(VENV)/bin/ruff format --check .
	$(VENV)/bin/mypy

bench: setup
	mkdir -p bench/results
	$(PY) bench/ingest.py --json bench/results/ingest.json
	$(PY) bench/read_egodex_holoassist.py --json bench/results/read_egodex_holoassist.json
	$(PY) bench/detect.py --json bench/results/detect.json
	$(PY) bench/export.py --json bench/results/export.json

compose-check: setup
	$(VENV)/bin/docker-compose -f docker-compose.yml config --quiet

clean:
	rm -rf $(DATA_DIR) .pytest_cache
