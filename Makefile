# One entry point. Every target runs the idempotent setup first (seconds when nothing changed).
.PHONY: setup lint test test-fast demo clean

VENV := .venv
export ROS_AUTOMATIC_DISCOVERY_RANGE := LOCALHOST

setup:
	@bash scripts/setup.sh

# ruff with the rule set in ruff.toml (.ci/run runs this before the tests).
lint: setup
	@$(VENV)/bin/ruff check .

# The full suite, as CI runs it; the pytest summary is the last line printed.
test: setup
	@$(VENV)/bin/python -m pytest

# Everything but the slow setup-idempotency check, for local iteration.
test-fast: setup
	@$(VENV)/bin/python -m pytest -m "not setup_check"

clean:
	rm -rf build $(VENV)

# The README's first command: replay the sample bag into nwm_node and write pictures to out/demo.
demo: setup
	@$(VENV)/bin/nwm demo
