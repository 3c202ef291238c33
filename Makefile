# armtwin: two commands on a fresh machine, `make run` and `make test`.
PY ?= python3
VENV := .venv
BIN := $(VENV)/bin

.PHONY: run test test-load lint bench clean system-deps firmware-deps firmware flash web-types

$(BIN)/python:
	$(PY) -m venv $(VENV)
	$(BIN)/pip install --quiet --upgrade pip

$(VENV)/.installed: pyproject.toml setup.py twin/arm/_scalar.c | $(BIN)/python
	$(BIN)/pip install --quiet -e .
	touch $@

$(VENV)/.installed-test: pyproject.toml setup.py twin/arm/_scalar.c | $(BIN)/python
	$(BIN)/pip install --quiet -e '.[test,bench]'
	touch $@ $(VENV)/.installed

# The dashboard's charting library (uPlot), pinned by web/package-lock.json; the server
# serves it from web/node_modules, so the page needs no CDN.
WEB_DEPS := web/node_modules/.installed
$(WEB_DEPS): web/package.json web/package-lock.json
	npm ci --prefix web --no-audit --no-fund --silent
	touch $@

# check_urdf (Debian's liburdfdom-tools) validates urdf/ in the tests; Debian's Chromium
# runs the dashboard's browser tests (Playwright drives it; it downloads no browser); g++
# builds the firmware's portable core for the host's tests; mosquitto is the MQTT broker the
# Sparkplug B tests run against.
system-deps: firmware-deps
	@{ command -v check_urdf >/dev/null && command -v chromium >/dev/null && \
		command -v g++ >/dev/null && command -v mosquitto >/dev/null; } || { \
		apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq \
		liburdfdom-tools chromium g++ mosquitto; }

# The firmware (firmware/README.md): Debian's AVR toolchain and Arduino core build it,
# simavr runs it in the tests, avrdude flashes a board.
AVR_PACKAGES := gcc-avr avr-libc arduino-core-avr arduino-mk avrdude simavr libsimavr-dev \
	libelf-dev pkg-config
firmware-deps:
	@{ command -v avr-gcc >/dev/null && test -f /usr/share/arduino/Arduino.mk && \
		test -f /usr/include/simavr/sim_avr.h && command -v avrdude >/dev/null && \
		command -v pkg-config >/dev/null; } || { \
		apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq \
		$(AVR_PACKAGES); }

# firmware/build/armtwin.elf and .hex for the board, libarmtwin_chip.so for the emulator
firmware: firmware-deps
	$(MAKE) -s -C firmware

# flash a Mega 2560 over its USB serial port: make flash PORT=/dev/ttyACM0
flash: firmware
	@test -n "$(PORT)" || { echo "make flash PORT=/dev/ttyACM0 (the board's serial port)"; \
		exit 2; }
	$(MAKE) -s -C firmware upload MONITOR_PORT=$(PORT)

# the dashboard's types (web/api.d.ts) from the API's OpenAPI; the tests check it is current
web-types: $(VENV)/.installed $(WEB_DEPS)
	$(BIN)/armtwin openapi > web/openapi.json
	node web/node_modules/openapi-typescript/bin/cli.js web/openapi.json -o web/api.d.ts
	rm web/openapi.json

run: $(VENV)/.installed $(WEB_DEPS)
	$(BIN)/armtwin serve

test: $(VENV)/.installed-test $(WEB_DEPS) system-deps firmware
	$(BIN)/ruff check .
	$(BIN)/mypy
	$(BIN)/python -m pytest -q -m lockstep -n 2 --durations=10
	$(BIN)/python -m pytest -q -m "not lockstep" --durations=15

# `make test`'s two runs with two busy-loop processes beside them (tests/under_load.py).
test-load: $(VENV)/.installed-test $(WEB_DEPS) system-deps firmware
	$(BIN)/python tests/under_load.py

$(VENV)/.installed-peers: pyproject.toml $(VENV)/.installed-test
	$(BIN)/pip install --quiet -e '.[test,bench,peers]'
	touch $@

bench: $(VENV)/.installed-peers firmware
	$(BIN)/python tests/bench/bench_core.py
	$(BIN)/python tests/bench/bench_link.py
	$(BIN)/python tests/bench/bench_sync.py
	$(BIN)/python tests/bench/bench_server.py
	$(BIN)/python tests/bench/bench_estop.py
	$(BIN)/python tests/bench/bench_fleet.py
	$(BIN)/python tests/bench/bench_cell.py
	$(BIN)/python tests/bench/bench_throughput.py
	$(BIN)/python tests/bench/bench_firmware.py
	$(BIN)/python tests/bench/bench_lockstep.py
	$(BIN)/python tests/bench/bench_load.py
	$(BIN)/python tests/bench/bench_health.py

clean:
	rm -rf $(VENV) .pytest_cache .ruff_cache .hypothesis firmware/build build twin/arm/_scalar.*.so
