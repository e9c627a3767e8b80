"""The demo's background process (evaluation/background.py): values by key, errors in one line,
the lowest CPU priority, nothing left running."""

from __future__ import annotations

import os
import time

import pytest

from ask4help.errors import Ask4HelpError
from ask4help.evaluation.background import Background


def test_jobs_run_in_order_in_one_low_priority_process_and_come_back_by_key():
    here = os.getpid()
    done = Background([("a", lambda: (os.getpid(), os.nice(0))), ("b", lambda: [1, 2, 3])])
    try:
        assert done.result("b") == [1, 2, 3]  # asked out of order: a's value is kept
        pid, nice = done.result("a")
        assert pid != here and nice == 19
        assert done.result("a")[0] == pid  # asked again: the same value
    finally:
        done.close()


def test_a_failed_job_is_its_one_line_error_and_later_jobs_do_not_run(tmp_path):
    def fail():
        raise Ask4HelpError("no such scene 'x'; expected one of a, b")

    later = tmp_path / "later"
    done = Background([("ok", lambda: 1), ("bad", fail), ("later", lambda: later.write_text("ran"))])
    try:
        assert done.result("ok") == 1
        with pytest.raises(Ask4HelpError, match="^no such scene 'x'; expected one of a, b$"):
            done.result("bad")
        with pytest.raises(Ask4HelpError, match="ended .* before job 'later' was done"):
            done.result("later")
        assert not later.exists()
    finally:
        done.close()


def test_a_bug_names_its_job_with_the_traceback():
    done = Background([("broken", lambda: 1 / 0)])
    try:
        with pytest.raises(RuntimeError, match="job 'broken' failed in the background process") as e:
            done.result("broken")
        assert "ZeroDivisionError" in str(e.value)
    finally:
        done.close()


def test_close_stops_a_job_still_running():
    done = Background([("slow", lambda: time.sleep(60))])
    t0 = time.perf_counter()
    done.close()
    assert time.perf_counter() - t0 < 10 and not done._proc.is_alive()
