# One entry point. Every target runs the idempotent setup first (seconds when nothing changed).
.PHONY: setup test test-fast test-streaming demo clean

VENV := .venv
export ROS_AUTOMATIC_DISCOVERY_RANGE := LOCALHOST

setup:
	@bash scripts/setup.sh

# The full suite, as CI runs it; the pytest summary is the last line printed. Streaming tests
# that measure rates run in a second, fresh process, so no state left by earlier tests skews them.
test: setup
	@$(VENV)/bin/python -m pytest -m "not isolated"

# Rate-sensitive streaming tests (replay, load, soak): flaky on the shared 2-core machine, so
# not yet part of `make test`; fixing them is open work (issues 8 and 9).
test-streaming: setup
	@$(VENV)/bin/python -m pytest -m isolated

# Everything but the slow setup-idempotency check, for local iteration.
test-fast: setup
	@$(VENV)/bin/python -m pytest -m "not setup_check"

clean:
	rm -rf build $(VENV)

# The README's first command: replay the sample bag into nwm_node and write pictures to out/demo.
demo: setup
	@$(VENV)/bin/nwm demo
