"""The Docker image is set up like `make setup`: same packages installed, the hand model built.

No Docker daemon here, so the image build itself is not run; the steps are compared instead."""

import re
from pathlib import Path

from openego_assets.detection.model import MODEL_FILENAME

REPO = Path(__file__).resolve().parent.parent
DOCKERFILE = (REPO / "Dockerfile").read_text()
# The project installed editable, with or without extras (the image adds `distributed`: Kubernetes).
INSTALL = r"pip install[^&]*-e '?\.(\[[\w,-]+\])?'?(\s|$)"
MAKEFILE = (REPO / "Makefile").read_text()


def _run_lines() -> list[str]:
    text = DOCKERFILE.replace("\\\n", " ")
    return [line[4:].strip() for line in text.splitlines() if line.startswith("RUN ")]


def _recipe(target: str) -> list[str]:
    lines = MAKEFILE.splitlines()
    i = next(n for n, line in enumerate(lines) if re.match(rf"^{re.escape(target)}\s*:", line))
    out = []
    for line in lines[i + 1 :]:
        if not line.startswith("\t"):
            break
        out.append(line.strip())
    return out


def test_the_image_builds_the_hand_model_like_make_setup():
    (make_cmd,) = _recipe("$(HAND_MODEL)")
    module = re.search(r"-m\s+(\S+)", make_cmd).group(1)
    assert module == "openego_assets.detection.model"
    assert any(re.search(rf"python\S*\s+-m\s+{re.escape(module)}\b", r) for r in _run_lines()), _run_lines()
    env = re.search(r"^ENV\s+OPENEGO_MODEL_DIR=(\S+)", DOCKERFILE, re.M)
    assert env, "the image must say where the model is (OPENEGO_MODEL_DIR)"
    assert any(MODEL_FILENAME in r for r in _run_lines())  # the build fails when no model was written
    # Built after the package is installed (the module is part of it).
    runs = _run_lines()
    install = next(i for i, r in enumerate(runs) if re.search(INSTALL, r))
    build = next(i for i, r in enumerate(runs) if module in r)
    assert install < build


def test_the_image_installs_the_packages_make_setup_installs():
    (install,) = [c for c in _recipe("$(STAMP)") if "pip install" in c and "-e" in c]
    assert re.search(r"-e\s+'?\.(\[dev\])?'?", install)
    assert any(re.search(INSTALL, r) for r in _run_lines())
    copied = set(re.findall(r"^COPY\s+(\S+)\s+\1\s*$", DOCKERFILE, re.M))
    pyproject = (REPO / "pyproject.toml").read_text()
    packages = re.findall(r'"(\w+)\*"', re.search(r"include = \[(.*?)\]", pyproject).group(1))
    assert set(packages) <= copied, set(packages) - copied
    assert "sql" in copied  # the catalog's views
