# reentry_estimator: set-up, demo, tests and benchmarks.
#
#   make demo    set up .venv if needed, then fly Table 1 through the nodes (three processes),
#                run the paper's Tables 2 and 3 offline and plot the flight (Figs. 4, 5): out/;
#                both models side by side: out/compare.png, every parameter: out/parameters.png
#   make test    set up .venv if needed, then run pytest on test/
#   make bench   set up .venv if needed, then run bench/bench_ekf.py, bench_nodes.py and bench_bag.py
#   make venv    only the set-up; make clean removes it
#   make mutation  mutation testing (mutmut, requirements-mutation.txt) of the decisions listed
#                in setup.cfg's [mutmut], in a copy of the tracked tree: build/mutation
#
# The venv gets the pinned requirements.txt, then the package itself with
# `pip install .` (non-editable: an editable install drops data_files, which
# ROS needs for the share/ tree). Tests therefore import the INSTALLED copy in
# .venv, not the source tree; the install stamp below reinstalls it whenever a
# source, config, manifest or requirement changes, so `make test` always tests
# what is in the tree. Running .venv/bin/pytest by hand after editing sources
# tests a stale copy (test/test_packaging.py says so): use `make test`.

VENV     := .venv
VENV_ABS := $(abspath $(VENV))
PY       := $(VENV)/bin/python
PIP      := $(PY) -m pip

# Interpreter used to create the venv: PYTHON=... to choose, else python3.11,
# else python3 if it is CPython 3.11.
PYTHON ?=
PY_CANDIDATES := $(or $(PYTHON),python3.11 python3)
IS_CPY311 := import sys, platform; sys.exit(not (sys.version_info[:2] == (3, 11) and platform.python_implementation() == 'CPython'))

# The ROS wheels lay their prefix at the venv root. Discovery is kept on this
# machine (no multicast on the network) for every ROS process we start.
ROS_ENV := VIRTUAL_ENV=$(VENV_ABS) PATH=$(VENV_ABS)/bin:$$PATH \
	AMENT_PREFIX_PATH=$(VENV_ABS) RMW_IMPLEMENTATION=rmw_fastrtps_cpp \
	ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST

# What a reinstall depends on. Directory mtimes catch added, removed and
# renamed modules and configs, which the file list alone would miss.
PKG_SOURCES := setup.py setup.cfg package.xml resource/reentry_estimator \
	$(wildcard config/*.yaml) $(wildcard config/*.xml) \
	$(shell find reentry_estimator -name '*.py' -not -path '*/__pycache__/*' 2>/dev/null) \
	$(shell find reentry_estimator config -type d -not -name __pycache__ 2>/dev/null)

.PHONY: demo test bench venv clean mutation

demo: venv
	mkdir -p out
	$(ROS_ENV) $(VENV)/lib/reentry_estimator/flight --json out/flight.json
	$(ROS_ENV) reentry-estimator paper --out out/
	rm -rf out/flight_bag
	$(ROS_ENV) reentry-estimator simulate --out out/flight_bag
	$(ROS_ENV) reentry-estimator estimate out/flight_bag --smooth --out out/
	$(ROS_ENV) reentry-estimator estimate out/flight_bag --smooth --model kelsey --out out/kelsey/
	$(ROS_ENV) reentry-estimator plot out/estimates.csv out/kelsey/estimates.csv --label ratio --label kelsey \
		--truth --out out/compare.png --parameters out/parameters.png

test: venv
	$(ROS_ENV) ROS_PYTHON_CHECK_FIELDS=1 $(VENV)/bin/pytest -n auto --dist loadfile test/ $(PYTEST_ARGS)

bench: venv
	$(ROS_ENV) $(PY) bench/bench_ekf.py
	$(ROS_ENV) $(PY) bench/bench_nodes.py
	$(ROS_ENV) $(PY) bench/bench_bag.py

# mutmut works in a mutants/ folder beside the sources and caches its verdicts there: it gets a
# copy of the tracked files (build/ is ignored by git), refreshed each time, so the work tree is
# never touched and a rerun only tests the mutants whose code or tests changed.
# MUTMUT_ARGS: mutant names to (re)run, e.g. '"reentry_estimator.core.convergence*"'; the
# survivors are listed at the end ('mutmut show NAME' in build/mutation shows one's diff).
MUTATION_DIR := build/mutation
mutation: venv
	$(PIP) install --disable-pip-version-check -q -r requirements-mutation.txt
	mkdir -p $(MUTATION_DIR)
	git ls-files -z | tar --null -T - -cf - | tar -xf - -C $(MUTATION_DIR)
	cd $(MUTATION_DIR) && $(ROS_ENV) nice $(VENV_ABS)/bin/mutmut run $(MUTMUT_ARGS); \
	  status=$$?; $(VENV_ABS)/bin/mutmut results | grep -v ': not checked$$'; exit $$status

venv: $(VENV)/.install.stamp

$(PY):
	@py=; for c in $(PY_CANDIDATES); do \
	  if command -v "$$c" >/dev/null 2>&1 && "$$c" -c "$(IS_CPY311)" 2>/dev/null; then py=$$c; break; fi; \
	done; \
	if [ -z "$$py" ]; then \
	  echo "error: no CPython 3.11 found (tried: $(PY_CANDIDATES))." >&2; \
	  echo "The ROS 2 Jazzy wheels (ros-jazzy-*) exist for CPython 3.11 only." >&2; \
	  echo "Install Python 3.11, or run: make PYTHON=/path/to/python3.11" >&2; \
	  exit 1; \
	fi; \
	echo "Creating $(VENV) with $$("$$py" -c 'import sys; print(sys.executable, sys.version.split()[0])')"; \
	"$$py" -m venv $(VENV)

$(VENV)/.requirements.stamp: requirements.txt | $(PY)
	$(PIP) install --disable-pip-version-check -r requirements.txt
	touch $@

# build/lib is cleared first: setuptools never prunes it, so a deleted module
# would otherwise live on in every later wheel.
$(VENV)/.install.stamp: $(VENV)/.requirements.stamp $(PKG_SOURCES)
	rm -rf build/lib build/lib-wrappers
	$(PIP) install --disable-pip-version-check --no-build-isolation .
	# Compile the numba kernels into the installed copy's cache (-I: not the source tree), so
	# that no node, test or worker process pays the compile. The old cache goes first: numba
	# keys a kernel on its own file's stamp only, so a kernel that inlines a changed function or
	# constant of another file (kernels/models.py's parameter slots) would load stale machine
	# code, and pip leaves the cache files, which no RECORD lists, behind.
	find $(VENV)/lib/python*/site-packages/reentry_estimator -name '*.nb[ic]' -delete
	$(PY) -I -m reentry_estimator.core.kernels
	touch $@

clean:
	rm -rf $(VENV) build *.egg-info out .pytest_cache
