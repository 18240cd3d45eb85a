# S2AG for Blender: set up, test, demo and package.
#
#   make demo       the bundled speech -> the demo mannequin keyed: out/s2ag_demo.{blend,bvh,rig.bvh,mp4}
#   make test       ruff, then the test suite (sets up .venv, the other Blenders and system
#                   packages first)
#   make test-fast  the quick tests: no Blender, none that takes seconds
#                   (pytest -m "not bpy and not slow"), under a minute
#   make blenders   Blender 4.2 LTS, 4.5 LTS and 5.2 LTS as bpy modules, for their tests
#   make lint       ruff only
#   make bench      the runtime benchmark (REFERENCE=DIR: beside the authors' generator)
#   make figures    the gesture figures of the bundled model and the rule baseline
#   make extension  validate the manifest; build dist/s2ag-<version>.zip (platform: no weights)
#                   and dist/s2ag-<version>-full-<platform>.zip (the CC BY-NC weights and
#                   pocketsphinx's wheels; `make wheels` fetches them into wheels/)
#   make clean      remove build outputs (keeps .venv; `make distclean` removes it too)

SHELL := /bin/bash

PYTHON311 ?= python3.11
VENV ?= .venv
PY ?= $(VENV)/bin/python
DIST ?= dist

# torch==2.13.0 matters: that CPU build lies on the development and CI machines' disk,
# any other version downloads a multi-GB CUDA build.
PIP_PACKAGES := bpy==5.0.1 torch==2.13.0 librosa numpy==1.26.4 soundfile safetensors matplotlib lmdb msgpack pytest ruff pocketsphinx==5.1.1
# The stamp names the package list, so a changed list reinstalls.
VENV_STAMP := $(VENV)/.s2ag-packages-$(shell echo "$(PIP_PACKAGES)" | md5sum | cut -c1-8)

# espeak-ng/sox/ffmpeg for speech tools; the rest is what bpy needs to import and render headless.
SYSDEPS := espeak-ng sox ffmpeg libegl1 libegl-mesa0 libgl1-mesa-dri libxrender1 \
	libxkbcommon0 libsm6 libxi6 libxxf86vm1 libx11-6

# A second, torch-free environment on numpy 2.x: Blender 5.1+ ships numpy 2, so the numpy
# engine is tested there too (tests/test_numpy2_engine.py).
VENV_NP2 ?= .venv-numpy2
NP2_STAMP := $(VENV_NP2)/.s2ag-numpy2

# The Blender releases animators run besides 5.0 (the main venv): the bpy module of each in its
# own environment, with the numpy that release ships (tests/test_blender_versions.py).
PYTHON313 ?= $(firstword $(wildcard $(shell pyenv root 2>/dev/null)/versions/3.13*/bin/python3.13) \
	$(shell command -v python3.13))
BLENDERS := .venv-bpy42 .venv-bpy45 .venv-bpy52

# pocketsphinx's wheels, which the full builds bundle (tools/build_extension.py): Python 3.11
# (Blender 4.2-5.0) and 3.13 (5.1+) on Linux x86_64, macOS universal2 and Windows amd64.
# Fetched by pip, never committed (wheels/ is ignored).
WHEELS_DIR := wheels
POCKETSPHINX := pocketsphinx==5.1.1
WHEEL_PLATFORMS := manylinux2014_x86_64 macosx_10_13_universal2 win_amd64
WHEEL_PYTHONS := 3.11 3.13
WHEELS_STAMP := $(WHEELS_DIR)/.s2ag-$(shell echo "$(POCKETSPHINX) $(WHEEL_PLATFORMS) $(WHEEL_PYTHONS)" | md5sum | cut -c1-8)

.PHONY: venv sysdeps blenders test test-fast lint demo bench figures extension wheels clean distclean

venv: $(VENV_STAMP) $(NP2_STAMP)

$(NP2_STAMP):
	@if [ ! -x "$(VENV_NP2)/bin/python" ]; then $(PYTHON311) -m venv "$(VENV_NP2)"; fi
	$(VENV_NP2)/bin/python -m pip install "numpy>=2,<3"
	@touch "$@"

$(VENV_STAMP):
	@if [ ! -x "$(VENV)/bin/python" ]; then \
		echo "venv: creating $(VENV) with $(PYTHON311)"; \
		$(PYTHON311) -m venv "$(VENV)"; \
	fi
	$(VENV)/bin/python -m pip install $(PIP_PACKAGES)
	@touch "$@"

wheels: $(WHEELS_STAMP)

$(WHEELS_STAMP): $(VENV_STAMP)
	mkdir -p "$(WHEELS_DIR)"
	for plat in $(WHEEL_PLATFORMS); do for py in $(WHEEL_PYTHONS); do \
		$(PY) -m pip download --no-deps --only-binary=:all: --platform $$plat \
			--python-version $$py -d "$(WHEELS_DIR)" "$(POCKETSPHINX)" || exit 1; \
	done; done
	@touch "$@"

blenders: $(addsuffix /.s2ag-bpy,$(BLENDERS))

.venv-bpy42/.s2ag-bpy:
	$(PYTHON311) -m venv .venv-bpy42
	.venv-bpy42/bin/python -m pip install bpy==4.2.23 numpy==1.26.4
	@touch "$@"

.venv-bpy45/.s2ag-bpy:
	$(PYTHON311) -m venv .venv-bpy45
	.venv-bpy45/bin/python -m pip install bpy==4.5.17 numpy==1.26.4
	@touch "$@"

.venv-bpy52/.s2ag-bpy:
	@if [ -z "$(PYTHON313)" ]; then echo "blenders: bpy 5.2 needs Python 3.13 (pyenv or PATH)"; exit 1; fi
	$(PYTHON313) -m venv .venv-bpy52
	.venv-bpy52/bin/python -m pip install bpy==5.2.3
	@touch "$@"

sysdeps:
	@if ! command -v dpkg-query >/dev/null 2>&1; then \
		echo "sysdeps: no dpkg here; install by hand if missing: $(SYSDEPS)"; exit 0; \
	fi; \
	missing=""; \
	for p in $(SYSDEPS); do \
		dpkg-query -W -f='$${Status}' "$$p" 2>/dev/null | grep -q "install ok installed" \
			|| missing="$$missing $$p"; \
	done; \
	if [ -z "$$missing" ]; then echo "sysdeps: all present"; exit 0; fi; \
	if [ "$$(id -u)" != 0 ]; then \
		echo "sysdeps: missing$$missing; not root, skipping (run 'sudo make sysdeps')"; exit 0; \
	fi; \
	echo "sysdeps: installing$$missing"; \
	export DEBIAN_FRONTEND=noninteractive; \
	apt-get update && apt-get install -y --no-install-recommends $$missing

lint: venv
	$(PY) -m ruff check .

test: venv blenders sysdeps wheels
	$(PY) -m ruff check .
	S2AG_REQUIRE_BLENDERS=1 $(PY) -m pytest tests -q

# The quick loop: the tests that run no Blender (not marked `bpy`, tests/conftest.py) and take
# no seconds (not marked `slow`); `make test` runs them all.
test-fast: venv
	$(PY) -m pytest tests -q -m "not bpy and not slow"

# The whole main job headless: bundled speech + transcript -> mannequin -> .blend, BVH, MP4.
# It replaces its own files in out/ (--overwrite), nothing else.
demo: venv sysdeps
	mkdir -p out
	$(PY) -m s2ag_blender --demo --out out --overwrite

bench: venv
	$(PY) bench/bench_runtime.py $(if $(REFERENCE),--reference $(REFERENCE))

# Does the bundled model follow the speech? Its gesture figures and the rule baseline's on the
# shared speech, every style, 8 takes (about 10 minutes on 2 cores).
figures: venv
	$(PY) -m model_runtime.training.evaluation.gesture_figures --model bundled=$$($(PY) -m model_runtime.bundled s2ag) --rules --expressiveness 2 --out out/figures

extension: venv wheels
	$(PY) tools/build_extension.py --out "$(DIST)"

clean:
	rm -rf "$(DIST)" build out .pytest_cache .ruff_cache
	find . -path "./$(VENV)" -prune -o -type d -name __pycache__ -prune -exec rm -rf {} +

distclean: clean
	rm -rf "$(VENV)" "$(VENV_NP2)" $(BLENDERS)
