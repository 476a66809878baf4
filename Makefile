# Two entry points: `make demo` and `make test`. Both install into .venv (idempotent).
SHELL := /bin/bash
PY ?= python3.11
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
# PyOpenGL pinned by pyrender (3.1.0) lacks OSMesaCreateContextAttribs; 3.1.10 is installed over it.
PYOPENGL := PyOpenGL==3.1.10
APT_PKGS := libusb-1.0-0 libosmesa6 libegl1 libegl-mesa0 libgl1-mesa-dri libopengl0 libgl1 libgomp1
# Only the tests need a browser (the QA report is opened in headless Chromium).
TEST_APT_PKGS := chromium
DEMO_DIR ?= demo_out
export PYOPENGL_PLATFORM ?= osmesa

.PHONY: install system-deps test-deps demo test clean

system-deps test-deps: PKGS = $(if $(filter test-deps,$@),$(TEST_APT_PKGS),$(APT_PKGS))
system-deps test-deps:
	@missing=""; for p in $(PKGS); do dpkg -s $$p >/dev/null 2>&1 || missing="$$missing $$p"; done; \
	if [ -n "$$missing" ]; then \
	  echo "apt-get install:$$missing"; \
	  SUDO=$$( [ "$$(id -u)" = 0 ] || echo sudo ); \
	  $$SUDO apt-get update -qq && DEBIAN_FRONTEND=noninteractive $$SUDO apt-get install -y -qq $$missing; \
	fi

$(STAMP): pyproject.toml
	$(MAKE) system-deps
	[ -x $(BIN)/python ] || $(PY) -m venv $(VENV)
	$(BIN)/pip install -q --upgrade pip setuptools wheel
	$(BIN)/pip install -q -e '.[test]'
	$(BIN)/pip install -q --no-deps $(PYOPENGL)
	$(BIN)/python -c "import nvsaug, torch, torchvision, pycolmap, pyrender, open3d, rosbags; print('install ok, torch', torch.__version__)"
	touch $(STAMP)

install: $(STAMP)

demo: install
	$(BIN)/python -m nvsaug.demo --out $(DEMO_DIR)

# The precision-sensitive tests run again on the bf16 MLP path (emulated where the CPU has no native bf16).
test: install test-deps
	$(BIN)/python -m pytest -q --timeout=900 tests
	NVSAUG_MLP_PRECISION=bf16 $(BIN)/python -m pytest -q --timeout=900 -m precision tests

clean:
	rm -rf $(VENV) $(DEMO_DIR)
