# The README's two commands: `make render` and `make test`.
# Each sets up what it needs on a fresh Debian machine, idempotently.

PYTHON ?= python3
VENV   := .venv
BIN    := $(VENV)/bin
DEBS   := libegl1 libegl-mesa0 libgl1-mesa-dri libgomp1 xvfb xauth dcm2niix orthanc orthanc-dicomweb dicom3tools
STAMP  := $(VENV)/.installed-stamp

.PHONY: setup sysdeps render test bench clean

sysdeps:
	@missing=""; for p in $(DEBS); do dpkg -s $$p >/dev/null 2>&1 || missing="$$missing $$p"; done; \
	if [ -n "$$missing" ]; then \
	  echo "installing Debian packages:$$missing"; \
	  SUDO=""; [ "$$(id -u)" -ne 0 ] && SUDO=sudo; \
	  $$SUDO apt-get update -qq && DEBIAN_FRONTEND=noninteractive $$SUDO apt-get install -y -qq $$missing; \
	fi

# uv installs the same packages as pip in about a third of the time (10 s against 32 s
# here); where uv cannot be had, pip does it.
$(STAMP): pyproject.toml Makefile
	@test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	@if $(BIN)/python -m pip install -q uv && \
	  $(BIN)/python -m uv pip install -q --python $(BIN)/python -e '.[test,jpeg,pacs]'; then \
	  echo "installed volrend and its dependencies into $(VENV) (uv)"; \
	else \
	  echo "uv failed; installing with pip"; \
	  $(BIN)/python -m pip install -q --upgrade pip && $(BIN)/python -m pip install -q -e '.[test,jpeg,pacs]'; \
	fi
	@touch $(STAMP)

setup: sysdeps $(STAMP)

out:
	@mkdir -p out

render: setup out
	$(BIN)/volrend render sample_data/ct_head.vti --preset ct-skin-bone -o out/ct_head.png --stats-json out/ct_head.json

test: setup
	$(BIN)/python -m pytest -q -p no:cacheprovider -n 2 --dist loadfile

bench: setup
	$(BIN)/volrend bench vtk --output bench/vtk_compare.json

clean:
	rm -rf $(VENV) out
