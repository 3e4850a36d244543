"""Shared fixtures. Tests that need a broker start their own Mosquitto on a free port."""

from __future__ import annotations

import os
import sys

# numpy's AVX-512 versions of exp, log, arccos, arctan2, power and the like differ from the C
# library's by a few units in the last place (its AVX2 and baseline versions are the C
# library's). The suite holds the compiled kernels to their numpy twins bit for bit, and a
# rebuilt default model to the shipped one byte for byte: both hold where numpy computes
# what libm computes, so numpy here (and in the commands the tests start) leaves its
# AVX-512 paths out. These are numpy 2.4's names for them; numpy ignores a feature the CPU
# lacks, and warns (ImportWarning, hidden by default) of a name it does not dispatch.
NUMPY_WITHOUT_AVX512 = "X86_V4 AVX512_ICL AVX512_SPR"
os.environ.setdefault("NPY_DISABLE_CPU_FEATURES", NUMPY_WITHOUT_AVX512)
if "numpy" in sys.modules:  # pragma: no cover - a plugin imported it before this file
    print(
        "conftest: numpy was imported before NPY_DISABLE_CPU_FEATURES was set; on an "
        "AVX-512 CPU the bit-for-bit tests may fail",
        file=sys.stderr,
    )

import pwd  # noqa: E402
import shutil  # noqa: E402
import signal  # noqa: E402
import socket  # noqa: E402
import subprocess  # noqa: E402
import threading  # noqa: E402
import time  # noqa: E402
from collections.abc import Callable, Iterator  # noqa: E402
from dataclasses import dataclass, field  # noqa: E402
from pathlib import Path  # noqa: E402

import pytest  # noqa: E402

# MuJoCo picks its OpenGL back end when first imported (by whichever test comes first):
# without a display, render headless with EGL, as CI does.
if not os.environ.get("DISPLAY") and not os.environ.get("WAYLAND_DISPLAY"):
    os.environ.setdefault("MUJOCO_GL", "egl")

SHARED = Path(__file__).resolve().parents[1].parent / "shared"
REAL_CAPTURE = SHARED / "data" / "fastrak" / "capture-2013-09-28.raw"
MOCAP = SHARED / "data" / "mocap"


def under_ci() -> bool:
    """Whether this run is CI's (``CI`` set to anything but empty, ``0`` or ``false``), where
    a test that cannot find what it needs fails instead of skipping."""
    return os.environ.get("CI", "").strip().lower() not in ("", "0", "false", "no")


def missing(what: str, fix: str, *, required: bool = False) -> None:
    """Skip the test for lack of ``what`` on a developer's machine; fail it under CI (or
    when ``required``): there, everything the suite needs must be there."""
    if required or under_ci():
        pytest.fail(f"{what} (required under CI: {fix})", pytrace=False)
    pytest.skip(f"{what} ({fix})", allow_module_level=True)


def require_shared(path: Path) -> Path:
    """``path`` in ``../shared`` (the FASTRAK captures, the mocap sets), or skip (fail
    under CI)."""
    if not path.exists():
        missing(
            f"shared data not found at {path}",
            "it lives in ../shared, beside the checkout",
        )
    return path


def require_mosquitto() -> None:
    """The Mosquitto binary, or skip (fail under CI or with STREAMPRIM_REQUIRE_MOSQUITTO)."""
    if not mosquitto_available():
        missing(
            "mosquitto binary not found",
            "install the 'mosquitto' package",
            required=bool(os.environ.get("STREAMPRIM_REQUIRE_MOSQUITTO")),
        )


def wait_until(
    condition: Callable[[], bool], timeout: float = 10.0, what: str = "condition"
) -> None:
    """Poll ``condition`` until it holds; fail the test after ``timeout`` seconds.

    For waiting on another process (a broker, a daemon) where no event can be awaited.
    """
    deadline = time.monotonic() + timeout
    tick = threading.Event()
    while not condition():
        if time.monotonic() > deadline:
            pytest.fail(f"timed out after {timeout} s waiting for {what}")
        tick.wait(0.01)


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@dataclass
class Mosquitto:
    """A real Mosquitto broker on a free loopback port, that a test can stop and restart."""

    workdir: Path
    port: int = field(default_factory=free_port)
    proc: subprocess.Popen[bytes] | None = None
    allow_anonymous: bool = True
    extra_conf: str = ""  # appended to the generated mosquitto.conf (e.g. a password_file)

    @property
    def url(self) -> str:
        return f"mqtt://127.0.0.1:{self.port}"

    def start(self) -> None:
        binary = shutil.which("mosquitto") or "/usr/sbin/mosquitto"
        conf = self.workdir / "mosquitto.conf"
        conf.write_text(
            f"listener {self.port} 127.0.0.1\n"
            f"allow_anonymous {'true' if self.allow_anonymous else 'false'}\n"
            "persistence true\n"
            f"persistence_location {self.workdir}/\n"
            "autosave_interval 1\n"
            "max_queued_messages 100000\n"
            f"log_dest file {self.workdir}/mosquitto.log\n"
            # Started as root, Mosquitto drops to the 'mosquitto' user, which cannot write
            # this test's private directory: no store would be saved, no log written, and
            # a durable session would not survive a restart. Stay the user we are.
            f"user {pwd.getpwuid(os.geteuid()).pw_name}\n" + self.extra_conf
        )
        self.proc = subprocess.Popen(
            [binary, "-c", str(conf)], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL
        )
        deadline = time.monotonic() + 10
        tick = threading.Event()
        while time.monotonic() < deadline:
            if self.proc.poll() is not None:
                raise RuntimeError(
                    f"mosquitto exited with {self.proc.returncode}; "
                    f"see {self.workdir}/mosquitto.log"
                )
            try:
                with socket.create_connection(("127.0.0.1", self.port), timeout=0.2):
                    return
            except OSError:
                tick.wait(0.02)
        raise RuntimeError("mosquitto did not start listening within 10 s")

    @property
    def store(self) -> Path:
        return self.workdir / "mosquitto.db"

    def save(self, timeout: float = 5.0) -> None:
        """Have the broker write its persistent store now (SIGUSR1) and wait until it has.

        What a killed broker brings back is what its last save held; a test that kills it
        saves first, as the autosave would have done in a broker that ran for a while.
        """
        if self.proc is None or self.proc.poll() is not None:
            raise RuntimeError("save(): the broker is not running")

        def stamp() -> tuple[int, int] | None:
            try:
                st = self.store.stat()
            except FileNotFoundError:
                return None
            return (st.st_ino, st.st_mtime_ns)

        before = stamp()
        self.proc.send_signal(signal.SIGUSR1)
        wait_until(lambda: stamp() not in (None, before), timeout, f"{self.store} to be saved")

    def stop(self) -> None:
        if self.proc is not None and self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(timeout=5)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        self.proc = None

    def kill(self) -> None:
        if self.proc is not None and self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait()
        self.proc = None


def mosquitto_available() -> bool:
    return shutil.which("mosquitto") is not None or Path("/usr/sbin/mosquitto").exists()


@pytest.fixture
def mosquitto(tmp_path: Path) -> Iterator[Mosquitto]:
    """A fresh Mosquitto for this test (never skipped under CI, see :func:`require_mosquitto`)."""
    require_mosquitto()
    broker = Mosquitto(workdir=tmp_path)
    broker.start()
    try:
        yield broker
    finally:
        broker.stop()


@pytest.fixture
def real_capture() -> Path:
    """The FASTRAK capture in ../shared (fails under CI when missing)."""
    return require_shared(REAL_CAPTURE)
