# Two entry points for a fresh machine (see README.md): `make demo` and `make test`.
# Both create the virtual environment in $(VENV) on first use and reuse it afterwards.
VENV ?= .venv
PY := $(VENV)/bin/python
# The CPU build of torch; on a CUDA machine use e.g. `make test TORCH_SPEC=torch`.
TORCH_SPEC ?= torch==2.13.0
DEMO_OUT ?= outputs/demo
PYTEST_ARGS ?=

.PHONY: demo test install clean-venv

install: $(VENV)/.installed

$(VENV)/.installed: pyproject.toml
	@ldconfig -p | grep -q libEGL_mesa || { echo "installing EGL/Mesa for headless rendering"; \
		apt-get update -qq && apt-get install -y -qq libegl1 libegl-mesa0 libgl1-mesa-dri; }
	python3 -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet "$(TORCH_SPEC)"
	$(PY) -m pip install --quiet -e ".[dev]"
	touch $@

demo: install
	$(PY) cli.py demo --out $(DEMO_OUT)

test: install
	$(PY) -m pytest $(PYTEST_ARGS)

clean-venv:
	rm -rf $(VENV)
