# Two commands on a fresh machine: `make demo` and `make test`.
# Both create (and then reuse) the virtual environment at .venv.
PYTHON ?= python3
VENV   := .venv
VPY    := $(VENV)/bin/python
PIP    := $(VPY) -m pip -q --disable-pip-version-check
# Build requirements installed into the venv so that rebuilds are incremental
# (pip --no-build-isolation + scikit-build-core's persistent build dir).
BUILD_REQS := scikit-build-core==1.1.2 nanobind==3.1.0 pin==4.1.0 cmeel-eigen==3.4.1 \
              cmeel-urdfdom-headers==3.0.0 mujoco==4.0.1
CORE_SRC := $(shell find control -path control/fuzz -prune -o -type f \( -name '*.cpp' -o -name '*.hpp' -o -name 'CMakeLists.txt' \) -print) CMakeLists.txt

.PHONY: demo test install clean
demo: $(VENV)/.installed
	$(VENV)/bin/wam demo

test: $(VENV)/.installed $(VENV)/.browser
	$(VPY) -m pytest -q

# The web viewer test renders in a real headless Chromium (Debian's; Playwright drives it).
$(VENV)/.browser: | $(VPY)
	command -v chromium >/dev/null || { apt-get update -q && apt-get install -y -q chromium; }
	touch $@

install: $(VENV)/.installed

$(VPY):
	$(PYTHON) -m venv $(VENV)
	$(PIP) install --upgrade pip

# torch first, pinned to the CPU wheel this machine keeps on disk: left to
# stable-baselines3's open range, pip would fetch a multi-GB CUDA build.
TORCH := torch==2.13.0

$(VENV)/.deps: pyproject.toml | $(VPY)
	$(PIP) install $(TORCH)
	$(PIP) install $(BUILD_REQS)
	touch $@

$(VENV)/.installed: $(VENV)/.deps $(CORE_SRC) pyproject.toml
	$(PIP) install --no-build-isolation -e ".[all,test]"
	touch $@

clean:
	rm -rf build $(VENV)
