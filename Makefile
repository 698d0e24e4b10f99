# bcjax: every target sets itself up (make install) on a fresh machine.
PY      := .venv/bin/python
STAMP   := .venv/.installed
DATA    := data/default.npz
# (The fast XLA CPU flag has one home: bcjax/_xla.py, applied by `import bcjax`.)
SMOKE   := $(or $(TMPDIR),/tmp)/bcjax-smoke

.PHONY: install browser test smoke mutants train train-sde data experiments bench docs clean

install: $(STAMP)

$(STAMP): pyproject.toml
	python3 -m venv .venv
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q -e '.[test]'
	touch $(STAMP)

# Debian's Chromium and ChromeDriver for the browser test (tests/test_view.py); where they cannot
# be installed (no apt-get, not root, no network) the test skips and says why (-rs prints it).
browser:
	@if command -v chromium >/dev/null && command -v chromedriver >/dev/null; then :; \
	elif command -v apt-get >/dev/null && apt-get update -qq && \
	    DEBIAN_FRONTEND=noninteractive apt-get install -y -qq chromium chromium-driver >/dev/null; then \
	    echo "make browser: installed $$(chromium --version 2>/dev/null)"; \
	else echo "make browser: could not install chromium + chromium-driver; tests/test_view.py will skip its browser test"; fi

# Two processes, one per core (pytest-xdist), each test file in one of them so that its module
# fixtures are built once; tests/conftest.py gives the run one JAX compilation cache.
test: $(STAMP) browser
	$(PY) -m pytest -q -rs -n 2 --dist loadfile -p no:cacheprovider tests

# The wheel in a fresh virtual environment outside the repository, used from
# another directory as a user's project would (tests/smoke_installed.py).
smoke: $(STAMP)
	rm -rf build/wheel $(SMOKE) && mkdir -p build/wheel
	$(PY) -m pip wheel -q --no-deps -w build/wheel .
	python3 -m venv $(SMOKE)/venv
	$(SMOKE)/venv/bin/python -m pip install -q build/wheel/bcjax-*.whl
	cp tests/smoke_installed.py $(SMOKE)/
	cd $(SMOKE) && venv/bin/python smoke_installed.py $(SMOKE)

# Mutation testing of the core (issue 15; not in CI: about 7 s to 1 min per mutant on 2 cores).
# mutmut 3 copies bcjax/ and assets/ into mutants/ and runs the [tool.mutmut] test selection of
# pyproject.toml there. Narrow it with MUTANTS, e.g. make mutants MUTANTS='bcjax.model.*'. One JAX
# compilation cache (keyed by the program, so a mutant's own programs never hit another's) serves every
# mutant. mutmut collects new tests only: after editing a test, delete mutants/mutmut-stats.json.
MUTANTS ?=
mutants: $(STAMP)
	env -u PYTHONPATH BCJAX_TEST_JAX_CACHE=$(CURDIR)/mutants/jaxcache .venv/bin/mutmut run --max-children 1 $(MUTANTS)
	env -u PYTHONPATH .venv/bin/mutmut results

$(DATA): $(STAMP)
	$(PY) -m bcjax.data --out $(DATA)

data: $(DATA)

train: $(DATA)
	$(PY) -m bcjax.train --data $(DATA) --out runs/default

# A trained default model, trained only if missing.
runs/default/meta.json: | $(DATA)
	$(MAKE) train

# Fine-tune runs/default with the SDE regulariser: the best cell at sigma 0.5, experiments/sde_refine.md's
# grid sigma0.5_lam3000-10000_smooth3e-4-3e-3 (refine in the loop, lambda 3000, smoothing 3e-4: closed loop
# -27.0% on held-out targets and -30.3% on the square against the lambda = 0 control; at sigma 1 use
# lambda 750, its grid sigma1_lam750-1500_smooth3e-4).
# A GPU job: ~100 s on one H200, impractical on 2 cores.
train-sde: runs/default/meta.json
	$(PY) -m bcjax.train --data $(DATA) --init-from runs/default --out runs/sde \
	    --lam 3000 --sigma 0.5 --refine 2 --sde-smooth 3e-4 --loss position --epochs 600 --lr 1e-3 \
	    --lr-schedule constant --sde-batch 1024 --sde-samples 4 --batch-size 0

experiments: runs/default/meta.json
	$(PY) experiments/sde_ablation.py
	$(PY) experiments/paper_eval.py

bench: $(STAMP)
	$(PY) -m bcjax.bench all --markdown

# The docs site (docs/, Sphinx + furo + myst-parser + autodoc) into build/docs/, warnings as errors as in CI.
# docs/check_api.py first: every name of bcjax.__all__ has its line on docs/api.md. The docs extra is
# installed on first use; the build reads nothing from the network (no intersphinx, no remote images).
docs: $(STAMP)
	@$(PY) -c "import sphinx, furo, myst_parser" 2>/dev/null || $(PY) -m pip install -q -e '.[docs]'
	$(PY) docs/check_api.py
	.venv/bin/sphinx-build -W --keep-going -b html docs build/docs

clean:
	rm -rf .venv runs data build dist
