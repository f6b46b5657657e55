"""quadarm bench's tables (pure pandas: no timing here; speed is measured by the bench itself)."""

import numpy as np
import pandas as pd

from mjx_quadarm import bench


def test_ratios_leave_out_the_cpu_baselines_batch():
    df = pd.DataFrame([
        {"plant": "tendon", "kind": "closed_loop", "batch": 128, "steps_per_s": 5.0e4},
        {"plant": "tendon", "kind": "physics_mjx", "batch": 128, "steps_per_s": 1.0e5},
        {"plant": "tendon", "kind": "cpu_mujoco_c", "batch": 64, "steps_per_s": 2.0e4},
    ])
    per_batch, best = bench.ratios(df)
    assert list(per_batch["batch"]) == [128]
    assert per_batch["closed/physics"].iloc[0] == 0.5
    assert not per_batch.isna().any().any()
    assert np.isclose(best.set_index("plant").loc["tendon", "mjx/cpu"], 2.5)
