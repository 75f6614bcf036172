# TunnelNav: `make demo` flies the built-in simulated tunnel; `make test` runs every test.
SHELL := /bin/bash
.PHONY: setup demo test bench lint lock clean sitl test-sitl

setup:
	@tools/setup.sh

demo: setup
	@./tunnelnav demo

test: setup
	@tools/run_tests.sh

# Real autopilots: build PX4 and ArduCopter SITL from fetched sources (tools/sitl.sh), fly them (test/sitl/).
sitl:
	@tools/sitl.sh

test-sitl: setup
	@tools/run_tests.sh test/sitl -n 0

bench: setup
	@./tunnelnav bench

lint: setup
	@source tools/env.sh && ruff check src test tools && hadolint docker/Dockerfile

# Re-pin requirements.lock from requirements.in in a throw-away venv.
lock:
	@tools/lock.sh

clean:
	rm -rf build install log .venv
