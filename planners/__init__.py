import scenarios.jit  # noqa: F401 - numba's cache directory and flags, set before any kernel compiles
