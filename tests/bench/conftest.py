"""The benchmark tests run torch on one thread (the CPU is shared), as the perception tests do."""

from tests.perception.conftest import _one_thread  # noqa: F401  (an autouse fixture, shared)
