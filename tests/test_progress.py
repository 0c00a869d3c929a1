"""Progress on stderr: tqdm's bar on a terminal; on a log, plain lines (no carriage returns),
at most one a minute and none in the first two minutes, so that a short command writes nothing
there and a long campaign or study shows how far it is."""

import io
import sys

import numpy as np

from btmg_oc import progress
from btmg_oc.learn import BOSettings, run_campaign


def _stderr(monkeypatch, tty: bool) -> io.StringIO:
    stream = io.StringIO()
    stream.isatty = lambda: tty  # type: ignore[method-assign]
    monkeypatch.setattr(sys, "stderr", stream)
    monkeypatch.delitem(sys.modules, "ipykernel", raising=False)
    return stream


def test_a_log_gets_lines_and_a_short_run_none(monkeypatch):
    log = _stderr(monkeypatch, tty=False)
    bar = progress.progress_bar(total=5, desc="short", unit="trial")
    for _ in range(5):
        bar.update(1)
    bar.close()
    assert log.getvalue() == ""  # under LOG_DELAY_S: nothing
    monkeypatch.setattr(progress, "LOG_DELAY_S", 0.0)
    monkeypatch.setattr(progress, "LOG_INTERVAL_S", 0.0)
    bar = progress.progress_bar(total=4, desc="long", unit="trial")
    hidden = progress.progress_bar(terminal_only=True, total=4, desc="per variation", unit="trial")
    for _ in range(4):
        bar.update(1)
        hidden.update(1)
    bar.close()
    hidden.close()
    text = log.getvalue()
    lines = text.splitlines()
    assert "\r" not in text and "\x1b" not in text and "per variation" not in text
    assert lines and all(line.startswith("long:") for line in lines), lines
    assert "4/4" in lines[-1] and "trial/s" in lines[-1]


def test_a_terminal_gets_the_bar(monkeypatch):
    tty = _stderr(monkeypatch, tty=True)
    bar = progress.progress_bar(total=3, desc="bar", unit="trial")
    bar.update(3)
    bar.close()
    assert "\r" in tty.getvalue() and "3/3" in tty.getvalue()
    off = _stderr(monkeypatch, tty=True)
    bar = progress.progress_bar(enabled=False, total=3, desc="off")
    bar.update(3)
    bar.close()
    assert off.getvalue() == ""


def test_a_campaign_on_a_log_writes_progress_lines(monkeypatch, tmp_path):
    log = _stderr(monkeypatch, tty=False)
    monkeypatch.setattr(progress, "LOG_DELAY_S", 0.0)
    monkeypatch.setattr(progress, "LOG_INTERVAL_S", 0.0)
    settings = BOSettings(n_iterations=3, n_startup=3, sampler="random")
    variations = np.array([[0.2, 0.3, 0.285], [0.1, 0.15, 0.295]])
    run_campaign("obstacle", variations, settings, storage=tmp_path / "c.journal", executor="serial", progress=True)
    lines = log.getvalue().splitlines()
    assert "\r" not in log.getvalue()
    assert any(line.startswith("obstacle campaign:") and "6/6" in line for line in lines), lines
    assert not any("obstacle-v000" in line for line in lines)  # per-variation bars: terminal only
