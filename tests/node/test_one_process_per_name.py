"""A process whose name is already alive on its head is refused: two plants would run two
clocks on one head, two controllers of a joint would write one checkpoint."""

from __future__ import annotations

import signal
import subprocess

from escher_support import escher_command, wait_for_token


def test_a_second_process_of_one_name_on_one_head_is_refused_in_one_line(router):
    first = subprocess.Popen(escher_command("run", "demo-controller", "--joint", "pan"),
                             env=router.env(), stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                             text=True, start_new_session=True)
    try:
        bus = router.client()
        try:
            assert wait_for_token(bus, f"escher/{router.head}/alive/demo-controller-pan"), "first is not up"
        finally:
            bus.close()
        second = subprocess.run(escher_command("run", "demo-controller", "--joint", "pan"),
                                env=router.env(), capture_output=True, text=True, timeout=60)
        assert second.returncode == 1, second.stderr
        lines = second.stderr.strip().splitlines()
        assert len(lines) == 1 and "already alive" in lines[0] and router.head in lines[0], second.stderr
        assert first.poll() is None, "the first one was disturbed"
    finally:
        first.send_signal(signal.SIGTERM)
        first.wait(timeout=30)
