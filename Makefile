# Two commands on a fresh machine: `make demo` and `make test`.
# Each creates .venv if it is missing and installs torch and the project into it.
# TORCH is the pip requirement for torch: the default takes the CPU wheel that lies on
# this project's machines; elsewhere choose your own, e.g. `make test TORCH=torch`.
PYTHON ?= python3
TORCH  ?= torch==2.13.0
VENV   := .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.installed

.PHONY: demo test install clean bench eval

$(PY):
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip

DEMO_STAMP := $(VENV)/.installed-demo

# The demo needs the ground truth and the figures only.
$(DEMO_STAMP): $(PY) pyproject.toml
	$(PY) -m pip install --quiet "$(TORCH)"
	$(PY) -m pip install --quiet -e ".[truth,viz]"
	touch $(DEMO_STAMP)

# The tests need everything, Ray included.
$(STAMP): $(PY) pyproject.toml
	$(PY) -m pip install --quiet "$(TORCH)"
	$(PY) -m pip install --quiet -e ".[dev,ray]"
	touch $(STAMP) $(DEMO_STAMP)

install: $(STAMP)

demo: $(DEMO_STAMP)
	$(VENV)/bin/ssao-torch demo --out docs/demo.png

# One pytest worker per core, each on one torch thread with OpenMP's passive wait: tiny
# tensor ops scale badly across threads, and spinning threads starve the other worker.
test: $(STAMP)
	OMP_NUM_THREADS=1 OMP_WAIT_POLICY=PASSIVE $(PY) -m pytest -n auto src tests

eval: $(STAMP)
	$(VENV)/bin/ssao-torch eval
	$(VENV)/bin/ssao-torch eval --scenes held-out --out docs/ACCURACY_HELD_OUT.md --figures docs/figures/held_out
	$(VENV)/bin/ssao-torch eval --true-normals --out docs/ACCURACY_TRUE_NORMALS.md --figures docs/figures/true_normals

bench: $(STAMP)
	$(PY) -m benchmarks

clean:
	rm -rf $(VENV) build src/*.egg-info .pytest_cache
