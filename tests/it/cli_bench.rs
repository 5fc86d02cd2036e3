//! The benchmarks from the command line: the evaluation benchmark runs the same episodes
//! both ways, the training and SAC benchmarks measure their peers in the same run.

use crate::common::{assert_fails, assert_ok, causil};

/// `bench eval` runs the same episodes batched over the cores and one at a time: they are
/// the same episodes exactly (an observation's action has the same bits in any batch), here
/// with 12 episodes in lockstep.
#[test]
fn the_evaluation_benchmark_runs_the_same_episodes_both_ways() {
    let out = causil()
        .args([
            "bench", "eval", "--env", "lander", "--episodes", "12", "--json",
        ])
        .output()
        .unwrap();
    assert_ok(&out);
    let r: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(r[0]["env"], "lander", "{r}");
    assert_eq!(r[0]["identical"], true, "{r}");
    let rate = |k: &str| r[0][k].as_f64().unwrap();
    assert!(
        rate("eval_steps_per_s") > 0.0 && rate("bare_steps_per_s") > 0.0,
        "{r}"
    );
    assert!(
        (rate("speedup") - rate("eval_steps_per_s") / rate("serial_steps_per_s")).abs()
            < 1e-9 * rate("speedup"),
        "{r}"
    );
}

/// `bench train --peer` runs the paper's PyTorch loops (Debian's python3-torch, the same
/// libtorch) on the same data in the same run, on the same torch threads: both sides of
/// every ratio are measured there, and the ratio is their quotient.
#[test]
fn the_training_benchmark_measures_its_peer_in_the_same_run() {
    let out = causil()
        .args([
            "bench", "train", "--episodes", "2", "--steps", "60", "--peer", "--threads", "2",
            "--json",
        ])
        // Outside the checkout: the peer script is built in, as the experts are.
        .current_dir(std::env::temp_dir())
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{stderr}");
    let r: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(r["baseline"], "peer measured in this run");
    assert_eq!(
        (&r["threads"], &r["peer"]["threads"]),
        (&2.into(), &2.into()),
        "{r}"
    );
    let f = |v: &serde_json::Value| v.as_f64().unwrap();
    for (ours, peer, speedup) in [
        ("bc_ms", "bc_ms", "speedup_bc"),
        ("residuil_ms", "residuil_ms", "speedup_residuil"),
        (
            "doubil_stage2_ms", "doubil_stage2_ms", "speedup_doubil_stage2",
        ),
        (
            "deepiv_stage1_ms", "deepiv_stage1_ms", "speedup_deepiv_stage1",
        ),
        ("dfiv_ms", "dfiv_ms", "speedup_dfiv"),
    ] {
        let (ours, peer, speedup) = (f(&r[ours]), f(&r["peer"][peer]), f(&r[speedup]));
        assert!(ours > 0.0 && peer > 0.0, "{r}");
        assert!((speedup - peer / ours).abs() < 1e-9 * speedup, "{r}");
    }
    assert!(
        r["peer"]["torch"].as_str().unwrap().starts_with("1.13"),
        "{r}"
    );
    // Each step's products against the machine's rate: a step runs below the peak (up to
    // the noise of a shared machine), and the floor is the products at the peak.
    let rooflines = r["rooflines"].as_array().unwrap();
    assert_eq!(rooflines.len(), 4, "{r}");
    for pair in rooflines {
        let roof = &pair[1];
        let (fraction, floor) = (f(&roof["fraction"]), f(&roof["floor_ms"]));
        assert!(fraction > 0.0 && fraction < 1.5, "{r}");
        assert!(
            (floor - 1e3 * f(&roof["step_gflop"]) / f(&roof["peak_gflops"])).abs() < 1e-9 * floor,
            "{r}"
        );
    }
}

/// `expert bench --peer` runs Stable-Baselines3's SAC (the environment `scripts/setup.sh`
/// makes, on Debian's torch) after ours, with the same steps, in the same run; the ratio is
/// the quotient of the two rates, both sides on the same torch threads; a robot Gymnasium
/// has no peer for is refused before any work. (A short budget, for time: 300 warm-up and
/// 100 timed steps.)
#[test]
fn the_sac_benchmark_measures_stable_baselines3_in_the_same_run() {
    let python = concat!(env!("CARGO_MANIFEST_DIR"), "/.venv-peer/bin/python");
    let bench = |env: &str| {
        causil()
            .args([
                "expert", "bench", "--env", env, "--warmup", "300", "--steps", "100",
            ])
            .args([
                "--act-calls", "10", "--peer", "--peer-python", python, "--threads", "2", "--json",
            ])
            .current_dir(std::env::temp_dir())
            .output()
            .unwrap()
    };
    let out = bench("half-cheetah");
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{stderr}");
    let r: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let f = |v: &serde_json::Value| v.as_f64().unwrap();
    assert_eq!(r["peer"]["env"], "HalfCheetah-v5", "{r}");
    assert_eq!(r["peer"]["steps"], 100, "{r}");
    assert_eq!(r["peer"]["sb3"], "2.4.1", "{r}");
    assert_eq!(
        (&r["threads"], &r["peer"]["threads"]),
        (&2.into(), &2.into()),
        "{r}"
    );
    let fraction = f(&r["update_roofline"]["fraction"]);
    assert!(fraction > 0.0 && fraction < 1.5, "{r}");
    assert!(
        r["baseline"]
            .as_str()
            .unwrap()
            .contains("measured in this run"),
        "{r}"
    );
    let (ours, theirs) = (f(&r["env_steps_per_s"]), f(&r["peer"]["steps_per_s"]));
    assert!(ours > 0.0 && theirs > 0.0, "{r}");
    assert!(
        (f(&r["ratio_vs_sb3"]) - ours / theirs).abs() < 1e-9 * ours / theirs,
        "{r}"
    );
    let out = bench("lander");
    assert_fails(&out, 1, &["no Stable-Baselines3 peer for lander"]);
}

/// `bench scale` runs each phase as a process of its own and polls its peak memory: every
/// phase has a wall time and a peak, the recordings hold the steps recorded, and each
/// learner's stages ran within the one pass over the training rows they were given.
#[test]
fn the_scaling_benchmark_measures_each_phase_as_its_own_process() {
    let dir = tempfile::tempdir().unwrap();
    let out = causil()
        .args([
            "bench", "scale", "--env", "lqg", "--sizes", "10,20", "--algos", "bc,dfiv",
            "--eval-episodes", "2", "--json", "--work-dir",
        ])
        .arg(dir.path())
        .output()
        .unwrap();
    assert_ok(&out);
    let r: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let f = |v: &serde_json::Value| v.as_f64().unwrap();
    let rows = r["rows"].as_array().unwrap();
    assert_eq!(rows.len(), 2, "{r}");
    for (row, episodes) in rows.iter().zip([10u64, 20]) {
        // LQG episodes are 200 steps long.
        assert_eq!(row["steps"], 200 * episodes, "{r}");
        assert!(f(&row["file_mb"]) > 0.0, "{r}");
        for cost in [&row["record"], &row["eval"]] {
            assert!(f(&cost["wall_s"]) > 0.0 && f(&cost["peak_mb"]) > 1.0, "{r}");
        }
        let fits = row["fits"].as_array().unwrap();
        assert_eq!(fits.len(), 2, "{r}");
        // A pass over the training rows (at most the 200 * episodes recorded) in
        // minibatches of 128 (BC) and 1024 (DFIV).
        for (fit, batch) in fits.iter().zip([128u64, 1024]) {
            assert!(f(&fit["cost"]["peak_mb"]) > 1.0, "{r}");
            let steps = fit["stages"][0]["steps"].as_u64().unwrap();
            assert!(
                steps >= 1 && steps <= (200 * episodes).div_ceil(batch),
                "{r}"
            );
        }
    }
}
