"""Child processes for the launcher tests (run by stack files, never imported by tests).

``python child.py router PORT``              a Zenoh router on 127.0.0.1:PORT
``python child.py token KEY LOG [DELAY]``    declare a liveliness token after DELAY s
``python child.py record LOG NAME``          append NAME to LOG, run until SIGTERM, log that
``python child.py append LOG NAME``          append NAME to LOG and exit 0
``python child.py flaky COUNTER FAILS``      exit 3 the first FAILS times, then run
``python child.py family PIDS``              fork a SIGTERM-ignoring grandchild, write pids
``python child.py exit CODE``                exit with CODE at once
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path


def _append(path: str, text: str) -> None:
    with open(path, "a", encoding="utf-8") as fh:
        fh.write(text + "\n")
        fh.flush()
        os.fsync(fh.fileno())


def _until_term() -> None:
    done = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: done.set())
    done.wait()


def main(argv: list[str]) -> int:
    kind, *rest = argv
    if kind == "router":
        from escher.zconf import ZenohSettings

        session = ZenohSettings(mode="router", listen=[f"tcp/127.0.0.1:{rest[0]}"]).open()
        print("router listening", flush=True)
        _until_term()
        session.close()
    elif kind == "token":
        from escher.zconf import ZenohSettings

        key, log = rest[0], rest[1]
        session = ZenohSettings.from_env().open()
        time.sleep(float(rest[2]) if len(rest) > 2 else 0.0)  # the behaviour under test
        _append(log, "token")
        token = session.liveliness().declare_token(key)
        print(f"declared {key}", flush=True)
        _until_term()
        token.undeclare()
        session.close()
    elif kind == "record":
        _append(rest[0], rest[1])
        print(f"recorded {rest[1]}", flush=True)
        _until_term()
        _append(rest[0], f"{rest[1]} stopped")
    elif kind == "append":
        _append(rest[0], rest[1])
    elif kind == "flaky":
        counter, fails = Path(rest[0]), int(rest[1])
        runs = int(counter.read_text()) if counter.exists() else 0
        counter.write_text(str(runs + 1))
        if runs < fails:
            print(f"run {runs + 1}: crashing", flush=True)
            return 3
        print(f"run {runs + 1}: up", flush=True)
        _until_term()
    elif kind == "family":
        grandchild = subprocess.Popen([sys.executable, "-c",
                                       "import signal, time\n"
                                       "signal.signal(signal.SIGTERM, signal.SIG_IGN)\n"
                                       "time.sleep(600)"])
        Path(rest[0]).write_text(f"{os.getpid()} {grandchild.pid}\n")
        print("family up", flush=True)
        _until_term()
    elif kind == "exit":
        print(f"exiting with {rest[0]}", flush=True)
        return int(rest[0])
    else:
        raise SystemExit(f"unknown child kind {kind!r}")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
