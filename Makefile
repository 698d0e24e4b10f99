# bcjax: every target sets itself up (make install) on a fresh machine.
PY      := .venv/bin/python
STAMP   := .venv/.installed
DATA    := data/default.npz
# (The fast XLA CPU flag has one home: bcjax/_util/xla.py, applied by `import bcjax`.)
CITMP   := $(or $(TMPDIR),/tmp)
SMOKE   := $(CITMP)/bcjax-smoke
# The whole tree that make install, make test and make docs use, pinned (Python 3.11, Linux x86_64, the test,
# dev and docs extras; make lock writes it). pyproject.toml holds ranges; this file, one tested point.
LOCK    := requirements.lock
# The oldest release of each direct dependency that pyproject.toml allows (its lower bounds), with
# their tree (make lock-lowest writes it): make ci-lowest installs bcjax against it.
LOWEST  := .ci/lowest.txt
# What the smoke test's fresh venv takes its versions from: the lock (make smoke), the lowest
# allowed (make ci-lowest) or nothing, so the newest allowed (make ci-newest).
SMOKE_CONSTRAINTS ?= -c $(LOCK)
# The core subset of the suite that make ci-lowest and ci-newest run (about 2 min on 2 cores): FK,
# the policy, losses, checkpoints, MJX simulation and the SDE rollouts, each against CPU MuJoCo, and
# a few IK tests. The slowest tests of the SDE and sim files (finite differences, gradients of
# random commands, the start/controller options, the feedback loop) are left to make test.
CORE_TESTS := tests/test_robot.py tests/test_model.py tests/test_loss.py tests/test_checkpoint.py \
	tests/test_sim.py tests/test_sde.py tests/test_ik.py::test_fk_jac_pose_matches_mj_jac_site \
	tests/test_ik.py::test_tool_tilt_matches_mujoco tests/test_ik.py::test_pose_task_matches_mujoco \
	tests/test_ik.py::test_small_ik_round_trip tests/test_ik.py::test_small_refine
CORE_DESELECT := not grad_matches_finite_differences and not no_nan_gradients and not start_and_controller_options and not feedback

.PHONY: install browser test smoke smoke-core ci-lowest ci-newest lock lock-lowest mutants train train-sde data \
	experiments bench docs lint typecheck clean

install: $(STAMP)

# The lock's tree first, then bcjax itself (editable) with no dependency of its own: pip resolves
# nothing, so every machine gets the same versions. (PYTHONWARNINGS: setuptools' notice that every
# editable install through its import finder prints, "Editable installation. Please be careful with
# folders ... named as your package", is informational and says nothing about this project.)
$(STAMP): pyproject.toml $(LOCK)
	python3 -m venv .venv
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q -r $(LOCK)
	PYTHONWARNINGS='ignore:Editable installation' $(PY) -m pip install -q --no-deps -e '.[test,dev]'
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

# The wheel in a fresh virtual environment outside the repository, used from another directory as a
# user's project would: first core only (.ci/core_only.py: import bcjax and the core API work and
# pull in none of matplotlib, viser, torch), then with the plot and view extras, where
# tests/smoke_installed.py imports every module of the wheel and trains a tiny policy.
smoke: $(STAMP)
	rm -rf build/wheel $(SMOKE) && mkdir -p build/wheel
	$(PY) -m pip wheel -q --no-deps -w build/wheel .
	python3 -m venv $(SMOKE)/venv
	$(SMOKE)/venv/bin/python -m pip install -q $(SMOKE_CONSTRAINTS) build/wheel/bcjax-*.whl
	cp tests/smoke_installed.py .ci/core_only.py $(SMOKE)/
	cd $(SMOKE) && venv/bin/python core_only.py
	$(SMOKE)/venv/bin/python -m pip install -q $(SMOKE_CONSTRAINTS) "$$(ls build/wheel/bcjax-*.whl)[plot,view]"
	cd $(SMOKE) && venv/bin/python smoke_installed.py $(SMOKE)

# The core subset (CORE_TESTS) on the smoke test's venv, with this checkout's tests and bcjax. Two
# processes, one per core; pytest's exit 5 (no test collected) fails here like any other.
smoke-core:
	$(SMOKE)/venv/bin/python -m pip install -q $(SMOKE_CONSTRAINTS) pytest pytest-xdist
	$(SMOKE)/venv/bin/python -m pip list 2>/dev/null | grep -E '^(jax|jaxlib|mujoco|mujoco-mjx|flax|optax|numpy|scipy) '
	PYTHONPATH=$(CURDIR) $(SMOKE)/venv/bin/python -m pytest -q -rs -n 2 --dist loadfile -p no:cacheprovider \
	    -k '$(CORE_DESELECT)' $(CORE_TESTS); rc=$$?; \
	if [ $$rc -eq 5 ]; then echo "make smoke-core: no test ran"; exit 1; fi; exit $$rc

# CI's two ends of pyproject.toml's ranges, each in a fresh venv of its own (about 5 min each):
# the lowest allowed versions (LOWEST; no torch, no test extra) and the newest the index serves.
ci-lowest: $(STAMP)
	$(MAKE) smoke smoke-core SMOKE=$(CITMP)/bcjax-lowest SMOKE_CONSTRAINTS='-c $(LOWEST)'
ci-newest: $(STAMP)
	$(MAKE) smoke smoke-core SMOKE=$(CITMP)/bcjax-newest SMOKE_CONSTRAINTS=

# Rewrite the lock (keeping its pins where pyproject.toml still allows them; make lock UV_FLAGS=-U
# takes the newest) and the lowest set. uv only compiles: pip installs. /opt/wheels holds the local
# CPU build of torch that the test extra's torch==2.13.0 takes here.
UV       := build/uv/bin/uv
UV_FLAGS ?=
UV_PLATFORM := --python-version 3.11 --python-platform x86_64-manylinux_2_28
$(UV):
	python3 -m venv build/uv
	build/uv/bin/python -m pip install -q uv
lock: $(UV)
	$(UV) pip compile -q $(UV_FLAGS) pyproject.toml --extra test --extra dev --extra docs --find-links /opt/wheels \
	    --emit-find-links $(UV_PLATFORM) --custom-compile-command 'make lock' -o $(LOCK)
lock-lowest: $(UV)
	printf 'pytest>=9.2.0\npytest-xdist>=3.8.0\n' > build/lowest-extra.in
	$(UV) pip compile -q pyproject.toml build/lowest-extra.in --extra plot --extra view --resolution lowest-direct \
	    $(UV_PLATFORM) --no-annotate --custom-compile-command 'make lock-lowest' -o $(LOWEST)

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

# Lint and format check (pyproject.toml's [tool.ruff]); `ruff check --fix . && ruff format .` mends most of it.
lint: $(STAMP)
	.venv/bin/ruff check .
	.venv/bin/ruff format --check .

# The public API's types as user code sees them (pyproject.toml's [tool.mypy]).
typecheck: $(STAMP)
	.venv/bin/mypy

clean:
	rm -rf .venv runs data build dist
