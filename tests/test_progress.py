"""Plain-line progress for logs: when it prints, and the rate and ETA it prints."""

import io

from rlihf_cli.progress import LineProgress


class Clock:
    def __init__(self):
        self.now = 1000.0

    def __call__(self):
        return self.now


def test_line_progress_prints_at_intervals_with_rate_and_eta_of_new_work_only():
    clock, out = Clock(), io.StringIO()
    with LineProgress(out, unit="steps", interval=30.0, clock=clock) as progress:
        progress.start("SAC dense", 1000, done=400)  # resumed: 400 steps were done before
        for _ in range(10):  # 10 steps per second
            clock.now += 1.0
            progress.advance(10)
            progress.describe(f"SAC dense ep {int(progress.done)}")
        lines = out.getvalue().splitlines()
        assert len(lines) == 1  # the first advance prints, the next 9 s stay quiet
        assert lines[0] == "SAC dense  410/1000 steps  10.00 steps/s  eta 0:00:59"
        clock.now += 29.0
        progress.advance(290)
        lines = out.getvalue().splitlines()
        assert len(lines) == 2 and lines[1] == "SAC dense ep 500  790/1000 steps  10.00 steps/s  eta 0:00:21"
        clock.now += 21.0
        progress.advance(210)  # the end prints even inside the interval
    lines = out.getvalue().splitlines()
    assert lines[2].startswith("SAC dense ep 500  1000/1000 steps  10.00 steps/s  eta 0:00:00")
    assert len(lines) == 3  # closing does not repeat the final line


def test_line_progress_prints_where_interrupted_work_stopped():
    clock, out = Clock(), io.StringIO()
    try:
        with LineProgress(out, interval=30.0, clock=clock) as progress:
            progress.start("evaluate", 100)
            progress.advance()
            clock.now += 2.0
            progress.advance(3)
            raise KeyboardInterrupt
    except KeyboardInterrupt:
        pass
    assert out.getvalue().splitlines()[-1] == "evaluate  4/100 items  2.00 items/s  eta 0:00:48"


def test_line_progress_notes_are_lines_and_unstarted_work_prints_nothing():
    out = io.StringIO()
    with LineProgress(out, interval=30.0, clock=Clock()) as progress:
        progress.note("resuming from the checkpoint at step 100")
    assert out.getvalue() == "resuming from the checkpoint at step 100\n"
