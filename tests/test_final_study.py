"""The final study (`docs/results/study/`, both tasks, 5 repetitions of today's protocol): its
report is what its records give, and its records regenerate from HEAD and its `study.json`.

- The default suite rewrites the report from the records (`--report-only`, no simulation)
  and replays a few of obstacle's records: BO start-up trials of a training variation and of
  Learned, and one Nearest Neighbor episode (no fit in its answer), chosen among those that
  replay to 1e-9 on each machine kind tried (below).
- `make test-slow` replays one episode of every method, on the repetitions made on a CPU of
  this one's kind. NumPy runs float64 kernels of its own on AVX-512 only, and OpenBLAS picks
  its kernels by CPU; a fitted answer (the GP sampler's and PerF's hyperparameters found by
  L-BFGS) and contact carry a last-bit difference on (`docs/results/study/README.md`,
  "Machines"). All of today's repetitions were made on one kind.
"""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest
from cpu_kind import EPYC_AVX512, describe, is_kind

from btmg_oc.cli import main
from btmg_oc.study.replay import replay_episode, replay_trials, study_config

STUDY = Path(__file__).resolve().parents[1] / "docs" / "results" / "study"
REPORT = ("table1.md", "table1.tex", "comparison.md", "differences.md")
FINISHED = all(
    (STUDY / task / f"rep{k}" / "episodes.jsonl").is_file() for task in ("obstacle", "push") for k in range(5)
)

pytestmark = pytest.mark.skipif(not FINISHED, reason="the final study has not finished all its repetitions")


def test_the_report_is_what_the_records_give(tmp_path):
    copy = tmp_path / "study"
    shutil.copytree(STUDY, copy, ignore=shutil.ignore_patterns(*REPORT, "*.journal"))
    assert main(["study", "all", "--report-only", "--out", str(copy), "--quiet"]) in (0, None)
    for name in REPORT:
        assert (copy / name).read_text() == (STUDY / name).read_text(), name


def test_obstacle_records_regenerate_from_head():
    # Records that replay on each kind tried (NumPy X86_V4 with OpenBLAS Haswell, as made;
    # X86_V3 with Haswell; X86_V4 with SkylakeX). Not all do: of 60 batches of 4 start-up
    # trials (repetitions 3, 4, 0; even variations; training and Learned), 5 departed on one of
    # the other kinds (rep 3 variation 5's Learned by 1.2 in a reward of -25440 with SkylakeX):
    # a last-bit difference that an episode carries on.
    for learned in (False, True):
        replay = replay_trials(STUDY, "obstacle", 3, 0, 4, learned=learned)
        assert replay.recorded.shape == (4, 7) and replay.equal, replay
    replay = replay_episode(STUDY, "obstacle", 4, "nn", "reality", 2)
    assert replay.equal, replay


# The repetitions by the machine kind that made them (NumPy's SIMD level, OpenBLAS's kernels).
MADE_ON = {"obstacle": [EPYC_AVX512] * 5, "push": [EPYC_AVX512] * 5}


@pytest.mark.slow
@pytest.mark.parametrize("task", ["obstacle", "push"])
def test_one_episode_of_every_method_regenerates_from_head(task):
    reps = [k for k, kind in enumerate(MADE_ON[task]) if is_kind(kind)]
    if not reps:
        pytest.skip(f"no {task} repetition was made on this machine's kind ({describe()})")
    for i, method in enumerate(study_config(STUDY).methods):
        replay = replay_episode(STUDY, task, reps[i % len(reps)], method, "nominal", (3 * i) % 20)
        assert replay.equal, replay
