"""Which XLA CPU emitters the test session compiles with (tests/conftest.py decides)."""

import os
import subprocess
import sys

EMITTERS_ENV = "JAXFILM_TEST_XLA_EMITTERS"
"""``legacy`` (the session's default where XLA knows the flag) or ``default``."""
LEGACY_EMITTERS = "--xla_cpu_use_fusion_emitters=false"
"""The ``XLA_FLAGS`` entry that selects XLA's older CPU emitters."""
USER_FLAGS_ENV = "JAXFILM_TEST_USER_XLA_FLAGS"
"""Where the session keeps ``XLA_FLAGS`` as it found them."""


def knows(flag: str) -> bool:
    """Whether this XLA accepts ``flag`` (an unknown one aborts the process that reads it)."""
    env = dict(os.environ, XLA_FLAGS=f"{os.environ.get('XLA_FLAGS', '')} {flag}".strip(),
               JAX_PLATFORMS="cpu")
    return subprocess.run([sys.executable, "-c", "import jax; jax.devices()"], env=env,
                          capture_output=True, timeout=120).returncode == 0


def user_flags() -> str:
    """``XLA_FLAGS`` as the session found them (for a process on the default emitters)."""
    return os.environ.get(USER_FLAGS_ENV, os.environ.get("XLA_FLAGS", ""))


def on_legacy() -> bool:
    """Whether this process compiles with the older emitters."""
    return LEGACY_EMITTERS in os.environ.get("XLA_FLAGS", "")


def child_flags(*flags: str) -> str:
    """``XLA_FLAGS`` for a child process that sets its own: ``flags`` on the session's
    emitters, nothing else inherited."""
    return " ".join(((LEGACY_EMITTERS,) if on_legacy() else ()) + flags)


def select() -> None:
    """Put this process on the session's emitters, before JAX starts: the controller (or a
    plain run) decides once, and its workers and the processes tests start inherit it."""
    os.environ.setdefault(USER_FLAGS_ENV, os.environ.get("XLA_FLAGS", ""))
    if EMITTERS_ENV not in os.environ:
        os.environ[EMITTERS_ENV] = "legacy" if knows(LEGACY_EMITTERS) else "default"
    if os.environ[EMITTERS_ENV] == "legacy" and not on_legacy():
        os.environ["XLA_FLAGS"] = f"{os.environ.get('XLA_FLAGS', '')} {LEGACY_EMITTERS}".strip()
