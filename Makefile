# Two entry points for a fresh Debian 12 machine: `make demo` and `make test`.
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed
SYSTEM_PACKAGES := libllvm19 libegl1 libgl1 libegl-mesa0 libgl1-mesa-dri chromium

.PHONY: setup demo test bench clean

setup: $(STAMP)

# Re-run only when the project's dependencies change; apt-get only for what is missing.
$(STAMP): pyproject.toml Makefile
	@missing=""; for p in $(SYSTEM_PACKAGES); do \
	  dpkg-query -W -f='$${Status}' $$p 2>/dev/null | grep -q "install ok installed" || missing="$$missing $$p"; \
	done; \
	if [ -n "$$missing" ]; then \
	  echo "installing system packages:$$missing"; \
	  apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq $$missing; \
	fi
	@test -x $(PY) || python3 -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q -e '.[test]' --config-settings editable_mode=compat
	@touch $(STAMP)

demo: setup
	$(VENV)/bin/ibr-harness run stonehenge

test: setup
	$(PY) -m pytest -q

bench: setup
	$(VENV)/bin/ibr-harness bench

# Everything the project made: the venv, outputs under reports/ (the committed baselines stay) and the
# render cache (the default one, with numba's compiled code in it, or $IBR_HARNESS_CACHE; .cache/ is where older
# versions kept it).
clean:
	rm -rf $(VENV) .cache "$${IBR_HARNESS_CACHE:-$${XDG_CACHE_HOME:-$$HOME/.cache}/ibr-harness}"
	find reports -mindepth 1 -maxdepth 1 ! -name baselines ! -name README.md -exec rm -rf {} +
