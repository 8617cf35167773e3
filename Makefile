# Entry points for a fresh machine (see README.md): `make demo`, `make test` and `make reproduce`.
# Each creates the virtual environment in $(VENV) on first use and reuses it afterwards.
VENV ?= .venv
PY := $(VENV)/bin/python
# The CPU build of torch; on a CUDA machine use e.g. `make test TORCH_SPEC=torch`.
TORCH_SPEC ?= torch==2.13.0
DEMO_OUT ?= outputs/demo
# more demo arguments, e.g. DEMO_ARGS="--overwrite true" to run it again into the same $(DEMO_OUT)
DEMO_ARGS ?=
PYTEST_ARGS ?=
# `make reproduce`: the demo's three tiny models (and the DIST baseline's DeepSDF) trained from scratch with their committed configs, then exported
# (weights only: app/shipped_weights.py) into $(WEIGHTS) with their SHA256SUMS.
REPRODUCE_OUT ?= outputs/reproduce
WEIGHTS ?= weights/tiny
# more arguments for each fit, e.g. REPRODUCE_ARGS=--overwrite=true to train again into a used $(REPRODUCE_OUT)
REPRODUCE_ARGS ?=
# the TransPoser-side models' training recipe (bounded starts, 120 epochs: docs/benchmarks.md), and the shipped
# TransPoser's second stage on top of it (60 epochs from the first stage's network, rotation losses x10)
RECIPE := configs/recipes/bounded_starts.yaml
FINETUNE := configs/recipes/rotation_finetune.yaml
# the best validation checkpoint of a run (ModelCheckpoint keeps one best-epoch=N.ckpt), found when the fit is done
BEST = $$(ls $(REPRODUCE_OUT)/$(1)/checkpoints/best-*.ckpt)

.PHONY: demo test reproduce install clean-venv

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
	$(PY) cli.py demo --out $(DEMO_OUT) $(DEMO_ARGS)

test: install
	$(PY) -m pytest $(PYTEST_ARGS)

reproduce: install
	$(PY) cli.py fit --config configs/deepddf_tiny.yaml --trainer.default_root_dir=$(REPRODUCE_OUT)/deepddf_tiny \
		$(REPRODUCE_ARGS)
	$(PY) cli.py fit --config configs/transposer_tiny.yaml --config $(RECIPE) \
		--trainer.default_root_dir=$(REPRODUCE_OUT)/transposer_tiny \
		--model.init_args.deepddf_checkpoint=$(call BEST,deepddf_tiny) $(REPRODUCE_ARGS)
	$(PY) cli.py fit --config configs/transposer_tiny.yaml --config $(RECIPE) --config $(FINETUNE) \
		--trainer.default_root_dir=$(REPRODUCE_OUT)/transposer_tiny_finetune \
		--model.init_args.deepddf_checkpoint=$(call BEST,deepddf_tiny) \
		--model.init_args.init_weights=$(call BEST,transposer_tiny) $(REPRODUCE_ARGS)
	$(PY) cli.py fit --config configs/transposer_tiny.yaml --config $(RECIPE) --config configs/ablations/baseline_ma.yaml \
		--trainer.default_root_dir=$(REPRODUCE_OUT)/baseline_ma_tiny \
		--model.init_args.deepddf_checkpoint=$(call BEST,deepddf_tiny) $(REPRODUCE_ARGS)
	$(PY) -m app.shipped_weights export $(call BEST,deepddf_tiny) $(WEIGHTS)/deepddf_tiny.ckpt
	$(PY) -m app.shipped_weights export $(call BEST,transposer_tiny_finetune) $(WEIGHTS)/transposer_tiny.ckpt
	$(PY) -m app.shipped_weights export $(call BEST,baseline_ma_tiny) $(WEIGHTS)/baseline_ma_tiny.ckpt
	$(PY) cli.py fit --config configs/deepsdf_tiny.yaml --trainer.default_root_dir=$(REPRODUCE_OUT)/deepsdf_tiny \
		$(REPRODUCE_ARGS)
	$(PY) -m app.shipped_weights export $(call BEST,deepsdf_tiny) $(WEIGHTS)/deepsdf_tiny.ckpt
	$(PY) -m app.shipped_weights checksums $(WEIGHTS)

clean-venv:
	rm -rf $(VENV)
