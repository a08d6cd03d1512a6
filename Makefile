# Two commands on a fresh machine: `make demo` and `make test`.
# Both create (and then reuse) the virtual environment at .venv.
PYTHON ?= python3
SHELL  := /bin/bash
# pipefail: a failed pip fails its target, though its output is filtered
.SHELLFLAGS := -o pipefail -c
VENV   := .venv
VPY    := $(VENV)/bin/python
# pip talks (what it fetches, and the C++ build's CMake/Ninja progress lines): a fresh
# machine's set-up takes minutes, and a person should see it move
PIP    := $(VPY) -m pip --disable-pip-version-check
PIP_NOISE := ^ *(Looking in|Requirement already satisfied|Link requires|WARNING: Location .* is ignored)
STAGE   = @printf '\n== %s  [%s]\n\n' $(1) "$$(date +%T)"
# Build requirements installed into the venv so that rebuilds are incremental
# (pip --no-build-isolation + scikit-build-core's persistent build dir).
BUILD_REQS := scikit-build-core==1.1.2 nanobind==3.1.0 pin==4.1.0 cmeel-eigen==3.4.1 \
              cmeel-urdfdom-headers==3.0.0 mujoco==4.0.1
CORE_SRC := $(shell find control -path control/fuzz -prune -o -type f \( -name '*.cpp' -o -name '*.hpp' -o -name 'CMakeLists.txt' \) -print) CMakeLists.txt

.PHONY: demo test install clean
demo: $(VENV)/.installed
	$(VENV)/bin/wam demo

test: $(VENV)/.complete $(VENV)/.browser
	$(VPY) -m pytest -q

# The web viewer test renders in a real headless Chromium (Debian's; Playwright drives it).
$(VENV)/.browser: | $(VPY)
	command -v chromium >/dev/null || { apt-get update -q && apt-get install -y -q chromium; }
	touch $@

install: $(VENV)/.complete

$(VPY):
	$(call STAGE,"stage 1: the virtual environment at $(VENV)")
	$(PYTHON) -m venv $(VENV)
	$(PIP) install -q --upgrade pip

# Stage 2 installs only what the C++ build needs; stage 3 compiles the core
# (pip install --no-deps -e .) while a second pip installs what the demo and
# the lab need beside it (the compile is CPU, the installs mostly unpacking;
# in sequence they took 129 s + 60 s on 2 cores); stage 4, for make test and
# make install, adds torch, the learning and the test tools. torch is pinned
# to the CPU wheel this machine keeps on disk: left to stable-baselines3's
# open range, pip would fetch a multi-GB CUDA build.
TORCH := torch==2.13.0
DEMO_EXTRAS := sim db viz lab
# each line of the two pips, prefixed with which it is
TAG     = sed -u 's/^/[$(1)] /'

$(VENV)/.deps: pyproject.toml | $(VPY)
	$(call STAGE,"stage 2: the C++ build's requirements")
	$(PIP) install --progress-bar off $(BUILD_REQS) 2>&1 | { grep --line-buffered -v -E '$(PIP_NOISE)' || true; }
	touch $@

# -v: scikit-build-core passes CMake's configure output and Ninja's [k/N] lines through
$(VENV)/.installed: $(VENV)/.deps $(CORE_SRC) pyproject.toml scripts/requirements.py
	$(call STAGE,"stage 3: the C++ core compiles [build] while the dependencies install [deps]; about 2 minutes")
	$(VPY) scripts/requirements.py $(DEMO_EXTRAS) > $(VENV)/requirements.txt
	( $(PIP) install --progress-bar off -r $(VENV)/requirements.txt 2>&1 \
	    | { grep --line-buffered -v -E '$(PIP_NOISE)' || true; } | $(call TAG,deps) ) & deps=$$!; \
	$(PIP) install -v --progress-bar off --no-build-isolation --no-deps -e . 2>&1 \
	    | { grep --line-buffered -v -E '$(PIP_NOISE)' || true; } | $(call TAG,build); build=$$?; \
	wait $$deps && exit $$build
	touch $@

$(VENV)/.complete: $(VENV)/.installed
	$(call STAGE,"stage 4: torch (CPU) with the learning and the test tools")
	$(VPY) scripts/requirements.py all test > $(VENV)/requirements-all.txt
	$(PIP) install --progress-bar off $(TORCH) -r $(VENV)/requirements-all.txt 2>&1 \
	    | { grep --line-buffered -v -E '$(PIP_NOISE)' || true; }
	touch $@

clean:
	rm -rf build $(VENV)
