# Set-up, tests and demo. Every target creates .venv and installs the pinned dependencies the
# first time (a few minutes); later runs reuse it (the stamp file below).
PYTHON ?= python3
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.ihoi-installed

.PHONY: setup test demo bench clean

setup: $(STAMP)

$(STAMP): requirements.txt setup.py
	@test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --disable-pip-version-check -r requirements.txt
	@# MediaPipe without its declared extras (jax, opencv-contrib, ...): see STACK notes in README.
	$(PY) -m pip install --quiet --disable-pip-version-check --no-deps mediapipe==0.10.21
	$(PY) -m pip install --quiet --disable-pip-version-check --no-deps -e .
	@touch $@

test: setup
	$(PY) -m pytest -q test

demo: setup
	$(PY) -m ihoi_ros.demo --output out/demo

bench: setup
	$(VENV)/bin/ihoi bench --json out/bench.json

clean:
	rm -rf $(VENV) out build *.egg-info
