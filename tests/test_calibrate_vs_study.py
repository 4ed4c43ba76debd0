"""Issue 28: calibrate holds to the study on arrangements with a lab's traits (rates of 44.1, 48 and 96 kHz,
blocks that are not powers of two, latency, 30-45 dB SPL of background noise, mic self-noise, gain spread:
arrangements.random_rig(lab=True)), and lambda auto (the larger of the discrepancy principle's and
leave-one-source-out cross-validation's) estimates better, over the arrangements, than the discrepancy
principle alone, the rule that lost accuracy when the noise floors fell: not on every one (on seed 302 it is
2.8 points worse; benchmarks/study_vs_run.py --lab has more rows, docs/design.md section 5 the reasons)."""

import numpy as np
import pytest
import yaml

from anc_audio import rig as rigs
from anc_audio import study
from anc_audio.arrangements import random_rig
from anc_audio.backends import open_backend
from anc_audio.calibration import calibrate, paths

SEEDS = (301, 302, 303)  # drawn for this test before any was run; spheres: their scenes are the exact series
RATIO = 1.15  # the bound: calibrate's estimation error within this times the study's


@pytest.fixture(scope="module")
def cases(tmp_path_factory):
    """Per seed: (arrangement, calibrate's estimation error with lambda auto, the study's, the discrepancy
    principle's alone from the same stages)."""
    out = []
    for seed in SEEDS:
        tmp = tmp_path_factory.mktemp(f"lab-{seed}")
        d = random_rig(seed, shape="sphere", lab=True)
        path = tmp / f"{d['name']}.yaml"
        path.write_text(yaml.safe_dump(d))
        rig = rigs.load(path)
        predicted = study.run_case(study.Case(rig, rig.control.frequency_hz))
        cal = calibrate(rig, open_backend(rig, cache_dir=tmp / "cache"), tmp / "cal", figures=False,
                        say=lambda line: None)
        noise_only = paths.from_stages(cal.rig, cal.stages["present"], cal.stages["removed"], "discrepancy")
        out.append((d["description"], cal.estimation_error, predicted["estimation_error"],
                    noise_only.estimation_error))
    return out


@pytest.mark.parametrize("n", range(len(SEEDS)))
def test_calibrate_holds_to_the_study_on_a_labs_arrangement(cases, n):
    what, measured, predicted, _ = cases[n]
    assert measured <= RATIO * predicted, cases[n]


def test_lambda_auto_estimates_better_than_the_discrepancy_principle_over_the_arrangements(cases):
    auto, noise_only = (np.mean([c[i] for c in cases]) for i in (1, 3))
    assert auto < noise_only, cases
