# Two entry points on a fresh Debian machine (as root): `make demo` and `make test`.
# Each creates .venv, installs the headless-GL Debian packages and the project if missing.
PY := .venv/bin/python
APT_PKGS := libegl1 libegl-mesa0 libgl1 libgl1-mesa-dri libgles2 libosmesa6
export MUJOCO_GL ?= egl

.PHONY: demo test lint setup system-deps

.venv/.installed: pyproject.toml
	@command -v apt-get >/dev/null && { dpkg -s $(APT_PKGS) >/dev/null 2>&1 || \
	  { apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq $(APT_PKGS); }; } || true
	@test -x $(PY) || python3 -m venv .venv
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q torch==2.13.0
	$(PY) -m pip install -q -e '.[dev]'
	@touch $@

setup: .venv/.installed

demo: setup
	.venv/bin/dydex demo

test: setup
	.venv/bin/ruff check src tests benchmarks
	.venv/bin/ruff format --check src tests benchmarks
	$(PY) -m pytest

lint: setup
	.venv/bin/ruff check --fix src tests benchmarks
	.venv/bin/ruff format src tests benchmarks
