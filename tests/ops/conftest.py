"""The ops run on one thread, as the model tests do."""

from tests.model.conftest import one_thread  # noqa: F401  (autouse: importing it here applies it to tests/ops)
