# Set-up, tests and demo. Every target creates .venv and installs the pinned dependencies the
# first time (a few minutes): the runtime's (requirements.txt) and the research extras' (setup.py),
# so that `make test` tests everything; later runs reuse it (the stamp file below).
PYTHON ?= python3
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.ihoi-installed

.PHONY: setup test demo bench clean

setup: $(STAMP)

$(STAMP): requirements.txt setup.py
	@test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --disable-pip-version-check -r requirements.txt
	@# MediaPipe without its declared extras (jax, opencv-contrib, ...): see docs/usage.md (Installing without make).
	$(PY) -m pip install --quiet --disable-pip-version-check --no-deps mediapipe==0.10.21
	@# The package with the extras (data engine, evaluation, ihoi batch) and pytest: setup.py.
	$(PY) -m pip install --quiet --disable-pip-version-check -e '.[data,eval,batch,test]'
	@touch $@

test: setup
	$(PY) -m pytest -q test

demo: setup
	$(PY) -m ihoi_ros.demo --output out/demo

bench: setup
	$(VENV)/bin/ihoi bench --json out/bench.json

clean:
	rm -rf $(VENV) out build *.egg-info
