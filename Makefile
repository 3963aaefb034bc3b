# amsmc front door. `make demo` and `make test` do all the set-up:
# Debian packages (apt-get as root, else the line to run), .venv from PyPI,
# and the out-of-source CMake build in build/.
.PHONY: all deps venv build test demo bench spy clean commission-demo

PYTHON3   ?= python3
VENV      := .venv
PY        := $(VENV)/bin/python
BUILD     := build
JOBS      ?= 2
DEPS_STAMP := $(BUILD)/.debian-deps
VENV_STAMP := $(VENV)/.installed
# The lcm wheel ships its CMake package inside site-packages.
LCM_DIR    = $(shell $(PY) -c "import lcm, os; print(os.path.realpath(os.path.join(os.path.dirname(lcm.__file__), '..', 'lib', 'lcm', 'cmake')))")
export AMSMC_BUILD_DIR := $(abspath $(BUILD))
export PYTHONPATH := $(abspath $(BUILD))/lcmtypes

all: build

$(DEPS_STAMP): tools/ensure_debian_deps.sh tools/ensure_host_settings.sh
	@bash tools/ensure_debian_deps.sh
	@bash tools/ensure_host_settings.sh
	@mkdir -p $(BUILD) && touch $@

deps: $(DEPS_STAMP)

$(VENV_STAMP): pyproject.toml $(DEPS_STAMP)
	@test -x $(PY) || $(PYTHON3) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet -e '.[dev]'
	@touch $@

venv: $(VENV_STAMP)

build: $(VENV_STAMP)
	cmake -S . -B $(BUILD) -DCMAKE_BUILD_TYPE=Release -Dlcm_DIR=$(LCM_DIR) -DPython3_EXECUTABLE=$(abspath $(PY)) > $(BUILD)/cmake-configure.log || { cat $(BUILD)/cmake-configure.log; exit 1; }
	cmake --build $(BUILD) -j $(JOBS)

test: build
	ctest --test-dir $(BUILD) --output-on-failure --no-tests=error -j $(JOBS)
	$(PY) -m pytest -q --durations=20

# The main job: every law on the paper-like scenario on the simulated rig, our
# Table 1 beside the paper's (out/demo). First, in a second, the offline check
# that the laws and the control model agree (out/offline).
demo: build
	$(BUILD)/cpp/amsmc-offline --config config/reference_controller.toml \
	    --trajectory config/trajectories/paper_like.toml --out out/offline --max-error-mm smc=1.0
	$(PY) -m pybench plot-offline out/offline
	$(PY) -m pybench compare scenarios/paper_like.toml --out out/demo

# Commissioning end to end on the virtual rig (README, "Deploying on a rig"): the virtual rig,
# the driver and the logger; commission, identify, build a controller, track the paper-like
# trajectory through the real-time chain. COMMISSION_RIG=other for config/other_rig.toml.
COMMISSION_RIG ?= reference
commission-demo: build
	$(PY) -m pybench commission-demo --rig config/$(COMMISSION_RIG)_rig.toml \
	    --commissioning config/commissioning/$(COMMISSION_RIG)_rig.toml --out out/commission/$(COMMISSION_RIG)

bench: build
	$(BUILD)/cpp/amsmc-bench-core
	$(BUILD)/cpp/amsmc-bench-loop --samples 9000 --internal-seconds 60
	$(PY) -m pybench bench

# lcm-spy with the project's types on its classpath, so that every channel
# decodes. LCM_URL defaults to the controller's default URL.
LCM_URL ?= udpm://239.255.76.67:7667?ttl=0
spy: build
	CLASSPATH=$(abspath $(BUILD))/lcmtypes/java/amsmc_lcmtypes.jar $(VENV)/bin/lcm-spy --lcm-url='$(LCM_URL)'

clean:
	rm -rf $(BUILD) out
