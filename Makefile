# boomstate: `make demo` runs the appliance's main job on the simulated crane, `make test` tests.
PYTHON ?= python3
VENV   := .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed

.PHONY: all venv cuda device-kit test lint demo bench recording clean install

# `make`: the venv and the particle filter's C libraries (the CUDA one where nvcc is installed)
all: venv cuda

venv: $(STAMP)

$(STAMP): pyproject.toml
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e '.[dev]'
	touch $(STAMP)

lint: $(STAMP)
	$(BIN)/ruff check .

# the host build always (its parity tests run everywhere); the CUDA library where nvcc is on
# the PATH, so that a compile error fails the tests
cuda:
	$(MAKE) --no-print-directory -C observers/cuda host
	@if command -v nvcc >/dev/null 2>&1; then \
	    $(MAKE) --no-print-directory -C observers/cuda device; \
	else \
	    echo "nvcc not found: the CUDA particle filter is not built (every CPU feature works without it)"; \
	fi

# the device kit (observers/cuda/kit.py): the references it carries to a GPU host, with the
# libraries, in observers/cuda/build (send that folder along; README, "The device kit"); the
# kernels compiled first, side by side (`boomstate warm`): the references alone compiled the
# particle filter's in one process, two minutes on a cold cache
device-kit: venv cuda
	$(BIN)/boomstate warm
	$(BIN)/python -m appliance.bench.device_kit
	@du -sh observers/cuda/build

# the kernels compiled first, side by side (`boomstate warm`): minutes saved on a cold cache
test: lint cuda
	$(BIN)/boomstate warm
	$(BIN)/python -m pytest -q

demo: $(STAMP)
	$(BIN)/boomstate demo

bench: $(STAMP)
	$(BIN)/boomstate bench

# regenerate the reference recording (a test checks that it is reproducible)
recording: $(STAMP)
	$(BIN)/boomstate sim --duration 40 --seed 1 --out recordings/cycle-40s.mcap

# Install as a service on a Debian-like device (as root): the package into its own venv under
# PREFIX, the unit, the service user, the example config (kept if one exists), and a warm
# kernel cache, so the first start is ready in seconds; the CUDA library when `make` built it.
# DESTDIR stages the files only.
PREFIX ?= /opt/boomstate
DESTDIR ?=
install:
	test -n "$(DESTDIR)" || test "$$(id -u)" = 0 || { echo "make install: run as root"; exit 1; }
	$(PYTHON) -m venv $(DESTDIR)$(PREFIX)/venv
	$(DESTDIR)$(PREFIX)/venv/bin/python -m pip install --quiet --upgrade pip
	$(DESTDIR)$(PREFIX)/venv/bin/python -m pip install --quiet .
	if [ -f observers/cuda/build/libboomstate_pf.so ]; then \
	    install -D -m 0755 observers/cuda/build/libboomstate_pf.so \
	        $(DESTDIR)$(PREFIX)/lib/libboomstate_pf.so; fi
	mkdir -p $(DESTDIR)/etc/systemd/system $(DESTDIR)/usr/lib/sysusers.d $(DESTDIR)/etc/boomstate
	sed 's#/opt/boomstate#$(PREFIX)#g' systemd/boomstate.service \
	    > $(DESTDIR)/etc/systemd/system/boomstate.service
	install -m 0644 systemd/boomstate.sysusers $(DESTDIR)/usr/lib/sysusers.d/boomstate.conf
	test -e $(DESTDIR)/etc/boomstate/boomstate.toml || \
	    install -m 0644 systemd/boomstate.toml $(DESTDIR)/etc/boomstate/boomstate.toml
	$(DESTDIR)$(PREFIX)/venv/bin/boomstate check-config $(DESTDIR)/etc/boomstate/boomstate.toml
	if [ -z "$(DESTDIR)" ]; then \
	    systemd-sysusers /usr/lib/sysusers.d/boomstate.conf 2>/dev/null || \
	        id boomstate >/dev/null 2>&1 || useradd --system --home-dir /var/lib/boomstate \
	            --shell /usr/sbin/nologin boomstate; \
	    install -d -o boomstate -g boomstate -m 0750 /var/cache/boomstate; \
	    runuser -u boomstate -- env BOOMSTATE_CACHE_DIR=/var/cache/boomstate \
	        $(PREFIX)/venv/bin/boomstate check-config --warm /etc/boomstate/boomstate.toml; \
	    systemctl daemon-reload 2>/dev/null || true; \
	    echo "installed: systemctl enable --now boomstate"; \
	fi

clean:
	rm -rf $(VENV) build *.egg-info .pytest_cache .ruff_cache observers/cuda/build
