"""Progress that fits where it is shown: no carriage-return redraws in a log, one line per phase."""
import io

from pierflow import progress


def test_a_log_gets_one_line_per_phase_and_no_redraws(monkeypatch):
    buf = io.StringIO()
    monkeypatch.setattr(progress, "on_terminal", lambda stream=None: False)
    bar = progress.bar(10, "collect demo", "rollout")
    assert isinstance(bar, progress.PhaseLine)
    bar.file = buf
    for _ in range(10):
        bar.update(1)
        bar.refresh()
    bar.set_postfix(loss="0.1")
    bar.close()
    bar.close()                               # closing twice prints once
    text = buf.getvalue()
    assert "\r" not in text and text.count("\n") == 1
    assert text.startswith("collect demo: 10/10 rollout in ") and "loss 0.1" in text
    assert progress.bar(5, "off", enabled=False) is None
