"""quadarm bench's tables and op counts (no timing here; speed is measured by the bench itself)."""

import numpy as np
import pandas as pd

from mjx_quadarm.bench import throughput as bench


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


def test_hlo_counts_and_the_proxy_table():
    text = """
  %a = f32[8]{0} fusion(%p0), kind=kLoop, calls=%fused_computation
  %b = (f32[8]{0}, s32[]) while(%t), condition=%cond, body=%body
  %c = f32[8]{0} custom-call(%a), custom_call_target="lapack_sgetrf_ffi"
  %d = f32[8]{0} fusion(%c), kind=kInput, calls=%fused_computation.1
"""
    assert bench.hlo_counts(text) == {"n_fusions": 2, "n_custom_calls": 1, "n_while": 1}
    row = lambda kind, f, b: {"plant": "tendon", "batch": 4, "kind": kind, "flops_per_vstep": f,  # noqa: E731
                              "bytes_per_vstep": b, "n_fusions": 10, "n_custom_calls": 0, "n_while": 1,
                              "carry_bytes_per_vehicle": 100.0}
    t = bench.proxy_table(pd.DataFrame([row("closed_loop", 3.0, 30.0), row("physics_mjx", 1.0, 10.0)]))
    assert t["bytes controller"].iloc[0] == 20.0 and t["flops closed"].iloc[0] == 3.0


def test_scaling_refuses_a_bad_layout_in_one_line(tmp_path, capsys):
    from mjx_quadarm import cli

    assert cli.main(["bench", "--scaling", "--layouts", "1x1,3y1", "--out", str(tmp_path / "b")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "layouts" in err[0] and "3y1" in err[0], err


def test_ratios_keep_the_batchings_apart():
    df = pd.DataFrame([
        {"plant": "model", "kind": k, "batching": b, "batch": 4096, "steps_per_s": r}
        for k, b, r in (("closed_loop", "vmap", 6.0e6), ("physics_mjx", "vmap", 1.0e7),
                        ("closed_loop", "soa", 3.0e7), ("physics_mjx", "soa", 5.0e7))])
    per_batch, _ = bench.ratios(df)
    got = per_batch.set_index("batching")
    assert np.isclose(got.loc["soa", "closed/physics"], 0.6) and np.isclose(got.loc["vmap", "closed/physics"], 0.6)
    assert np.isclose(got.loc["soa", "us_per_step closed"], 4096 / 3.0e7 * 1e6)


def test_an_unknown_batching_is_one_line(tmp_path, capsys):
    from mjx_quadarm import cli

    assert cli.main(["bench", "--batching", "vmap,simd", "--out", str(tmp_path / "b")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "batching" in err[0] and "simd" in err[0], err


def test_operations_are_counted_once_and_only_where_they_are_used():
    """The op count (``bench.ops``): a dot counts its multiply-adds, a repeated operation once (XLA's
    CSE), a dead one not at all, data movement apart; the loop's step has its named stages."""
    import jax
    import jax.numpy as jnp

    from mjx_quadarm.bench import ops

    def f(m, v):
        dead = jnp.exp(v)  # noqa: F841  unused: dropped
        with jax.named_scope("here"):
            w = m @ v  # 3 x (3 mul + 2 add)
        return jnp.sin(w) + jnp.sin(w), v[0:2]  # sin once (3) + add (3); the slice is a move

    c, m = ops.count(jax.make_jaxpr(f)(jnp.ones((3, 3)), jnp.ones(3)).jaxpr)
    assert dict(c) == {"here": 15, "(top)": 6} and sum(m.values()) == 2
    r = ops.ops_by_stage("model", depth=1)
    assert {"terms", "estimate", "feedforward", "control", "observe", "actuate"} <= set(r["stages"])
    assert r["stages"]["actuate"] > r["stages"]["control"] > 0 and r["total"] == sum(r["stages"].values())
