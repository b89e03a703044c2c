# Two commands do all set-up on a fresh Debian machine (as root):
#   make demo   run the main job on the embedded synthetic default into work-data/demo (make demo
#               OUT=DIR: into DIR) and compare its tables with the committed reference in reports/
#   make test   run the whole test suite and build the manual (make test-fast: without the slow
#               end-to-end tests and the manual)
# Both install the system packages and the locked Python environment (requirements/lock.txt) first;
# re-running skips finished set-up. `make lock` regenerates the lock (see the README, "Locked environment").

PYTHON ?= python3
VENV := .venv
PY := $(VENV)/bin/python
LOCK := requirements/lock.txt
# The venv holds exactly the lock: after a change of the lock, changed pins are installed and
# distributions the lock no longer lists are uninstalled.
LOCK_STAMP := $(VENV)/.locked
# The project itself (editable, no dependencies: they all come from the lock).
STAMP := $(VENV)/.installed
SYSTEM_STAMP := .system-packages.stamp
# Open3D's CPU wheel links libusb-1.0; OpenCV (headless) and torch need libgomp1.
APT_PACKAGES := libusb-1.0-0 libgomp1
# The lock pins torch's CPU build (2.13.0+cpu), which PyPI does not have: pip takes it from the
# machine's wheel folder where there is one, else from PyTorch's CPU index.
TORCH_WHEELS := $(if $(wildcard /opt/wheels),--find-links /opt/wheels,--extra-index-url https://download.pytorch.org/whl/cpu)
PIP_INSTALL := $(PY) -m pip install -q --disable-pip-version-check

# The manual (Sphinx; docs/conf.py): warnings, broken cross-references included, are errors.
DOCS_BUILD := docs/_build
SPHINX := $(PY) -m sphinx -c docs -W --keep-going -n -q -j auto -b html

.PHONY: demo reference test test-fast lint docs setup lock clean-setup

$(SYSTEM_STAMP):
	@if command -v apt-get >/dev/null 2>&1 && ! dpkg -s $(APT_PACKAGES) >/dev/null 2>&1; then \
		echo "installing system packages: $(APT_PACKAGES)"; \
		apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq $(APT_PACKAGES); \
	fi
	@touch $@

$(LOCK_STAMP): $(LOCK) $(SYSTEM_STAMP)
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PIP_INSTALL) $(TORCH_WHEELS) --require-hashes --no-deps -r $(LOCK)
	$(PY) -m chore_eval.common.lock prune
	@touch $@

$(STAMP): $(LOCK_STAMP) pyproject.toml
	$(PIP_INSTALL) --no-deps --no-build-isolation -e .
	$(PY) -m chore_eval.common.lock check
	@touch $@

setup: $(STAMP)

# Everything the demo writes goes under OUT (git-ignored by default); it ends with one verdict per
# table against the committed reference and exits non-zero when one differs beyond its tolerance.
OUT ?= work-data/demo
demo: $(STAMP)
	$(PY) -m chore_eval.demo --out $(OUT)

# Maintainers only: regenerate the committed reference (reports/demo, reports/ablation) from a fresh
# run, with the machine it ran on in machine.json (docs/demo.md, "Regenerating the reference").
REFERENCE_WORK := work-data/reference
reference: $(STAMP)
	rm -rf $(REFERENCE_WORK)
	$(PY) -m chore_eval.demo --out $(REFERENCE_WORK) --write-reference

test: $(STAMP)
	$(PY) -m ruff check .
	$(PY) -m pytest -q -ra
	$(SPHINX) . $(DOCS_BUILD)/html

docs: $(STAMP)
	$(SPHINX) . $(DOCS_BUILD)/html
	@echo "docs: $(DOCS_BUILD)/html/docs/index.html"

test-fast: $(STAMP)
	$(PY) -m ruff check .
	$(PY) -m pytest -q -ra -m "not slow"

lint: $(STAMP)
	$(PY) -m ruff check .

# Regenerate requirements/lock.txt from pyproject.toml and requirements/lock.in, keeping the pins that
# still fit (`make lock UPGRADE=1`: the newest allowed versions); the next make rebuilds the venv.
lock: $(STAMP)
	$(PY) -m chore_eval.common.lock update $(if $(UPGRADE),--upgrade,)

clean-setup:
	rm -rf $(VENV) $(SYSTEM_STAMP)
