# The two commands: `make demo` and `make test`. Both set up .venv when it is missing.
PYTHON ?= python3
VENV ?= .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed
# Debian packages the stack needs at run time (open3d-cpu loads libusb); the tests also drive
# the web map in a real browser (Debian's chromium and its driver).
SYSTEM_PACKAGES := libusb-1.0-0
TEST_PACKAGES := $(SYSTEM_PACKAGES) chromium chromium-driver

.PHONY: demo test test-all bench lint sysdeps testdeps clean
PACKAGES ?= $(SYSTEM_PACKAGES)

$(STAMP): pyproject.toml
	@test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet -e '.[dev]'
	@touch $(STAMP)

# Install missing Debian packages when we can (root with apt); otherwise say what is missing.
sysdeps:
	@missing=""; for p in $(PACKAGES); do dpkg -s $$p >/dev/null 2>&1 || missing="$$missing $$p"; done; \
	if [ -n "$$missing" ]; then \
	  if [ "$$(id -u)" = 0 ] && command -v apt-get >/dev/null; then \
	    echo "installing$$missing"; (apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq $$missing) >/dev/null \
	      || echo "warning: could not install$$missing"; \
	  else echo "warning: missing Debian packages:$$missing (sudo apt-get install$$missing)"; fi; \
	fi

demo: $(STAMP) sysdeps
	$(VENV)/bin/causalnav demo

testdeps:
	@$(MAKE) --no-print-directory sysdeps PACKAGES="$(TEST_PACKAGES)"

test: $(STAMP) testdeps
	$(PY) -m pytest

test-all: $(STAMP) testdeps
	$(PY) -m pytest -m ''

bench: $(STAMP)
	$(PY) -m bench.bus

lint: $(STAMP)
	$(VENV)/bin/ruff check shared services bench tests

clean:
	rm -rf $(VENV) .pytest_cache .hypothesis *.egg-info
