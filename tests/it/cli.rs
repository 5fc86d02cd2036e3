//! The command line as a user meets it: help, version, exit codes, Ctrl-C.

use std::process::Command;
use std::time::{Duration, Instant};

use causil::env::EnvName;
use causil::nn::nets::NetConfig;
use causil::policy::file::{save, PolicyMeta};
use causil::policy::network::NetPolicy;

use crate::common::{assert_fails, assert_ok, causil};

#[test]
fn help_and_version_explain_the_tool() {
    let out = causil().arg("--help").output().unwrap();
    assert!(out.status.success());
    let text = String::from_utf8(out.stdout).unwrap();
    for command in [
        "record", "train", "eval", "detect", "kappa", "demo", "expert", "inspect",
    ] {
        assert!(text.contains(command), "--help does not list {command}");
    }
    let out = causil().arg("--version").output().unwrap();
    assert!(String::from_utf8(out.stdout)
        .unwrap()
        .contains(env!("CARGO_PKG_VERSION")));
    let out = causil().args(["train", "--help"]).output().unwrap();
    let text = String::from_utf8(out.stdout).unwrap();
    assert!(
        text.contains("--weight-decay") && text.contains("--anchor") && text.contains("--game-lr")
    );
}

#[test]
fn bad_input_exits_with_a_message_not_a_panic() {
    let out = causil()
        .args(["inspect", "/no/such/file.mcap"])
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(1));
    let err = String::from_utf8(out.stderr).unwrap();
    assert!(
        err.contains("/no/such/file.mcap") && !err.contains("panicked"),
        "{err}"
    );
    let out = causil()
        .args(["env", "info", "--env", "walker"])
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(2), "a usage error is exit code 2");
}

#[test]
fn ctrl_c_during_record_keeps_the_complete_episodes() {
    let dir = tempfile::tempdir().unwrap();
    // A 2x256 MLP expert, so an episode takes a noticeable time.
    let env = EnvName::HalfCheetah.make(None).unwrap();
    let spec = env.spec().clone();
    let net = NetConfig::default();
    let policy = NetPolicy::random(spec.obs_dim, spec.act_dim, &net, 3).unwrap();
    let expert = dir.path().join("expert.policy");
    save(
        &expert,
        &policy,
        &PolicyMeta::new(&spec, net, "random", serde_json::json!({})),
    )
    .unwrap();

    let out = dir.path().join("demos.mcap");
    let mut child = causil()
        .args(["record", "--env", "half-cheetah", "--episodes", "500", "-o"])
        .arg(&out)
        .arg("--expert")
        .arg(&expert)
        .spawn()
        .unwrap();
    // Wait until the first episode is recorded (the temporary file then holds more than
    // its header: each episode is flushed as one chunk), then interrupt it; no fixed
    // wait, whatever the machine's load.
    let partial = || !crate::common::temp_files(&out).is_empty();
    let recorded = || {
        crate::common::temp_files(&out)
            .iter()
            .any(|p| std::fs::metadata(p).is_ok_and(|m| m.len() > 32 << 10))
    };
    let start = Instant::now();
    while !recorded() {
        assert!(
            start.elapsed() < Duration::from_secs(120),
            "no episode recorded"
        );
        std::thread::sleep(Duration::from_millis(20));
    }
    let killed = Command::new("kill")
        .args(["-INT", &child.id().to_string()])
        .status()
        .unwrap();
    assert!(killed.success());
    let status = child.wait().unwrap();
    assert_eq!(status.code(), Some(130), "interrupted runs exit with 130");
    let recording = causil::data::Recording::open(&out).unwrap();
    let n = recording.episodes.len();
    assert!((1..500).contains(&n), "{n} episodes kept");
    assert!(recording.episodes.iter().all(|e| e.steps.len() == 1000));
    assert!(!partial());
}

/// The JSON report of `causil demo --quick --json` with `args`, writing into `dir`.
fn quick_demo(dir: &std::path::Path, args: &[&str]) -> serde_json::Value {
    let out = causil()
        .args(["demo", "--quick", "--json"])
        .args(args)
        .arg("--output")
        .arg(dir)
        .output()
        .unwrap();
    assert_ok(&out);
    serde_json::from_slice(&out.stdout).unwrap()
}

#[test]
fn a_demo_of_another_env_runs_one_act_at_that_envs_noise() {
    let dir = tempfile::tempdir().unwrap();
    let report = quick_demo(dir.path(), &["--env", "lqg"]);
    let acts = report["acts"].as_array().unwrap();
    assert_eq!(acts.len(), 1);
    assert_eq!(acts[0]["act"]["env"].as_str(), Some("lqg"));
    // The LQG system's default sigma is 1, not the half-cheetah's 3.
    assert_eq!(acts[0]["act"]["noise"]["sigma"].as_f64(), Some(1.0));
}

#[test]
fn the_quick_demo_compares_every_learner_in_two_acts() {
    let dir = tempfile::tempdir().unwrap();
    let report = quick_demo(dir.path(), &[]);
    let acts = report["acts"].as_array().unwrap();
    assert_eq!(acts.len(), 2);
    let names = |act: &serde_json::Value| -> Vec<String> {
        act["rows"]
            .as_array()
            .unwrap()
            .iter()
            .map(|r| r["name"].as_str().unwrap().to_string())
            .collect()
    };
    assert_eq!(
        names(&acts[0]),
        ["expert", "bc", "doubil", "residuil", "2sls", "oracle"]
    );
    assert_eq!(
        names(&acts[1]),
        ["expert", "bc", "doubil", "residuil", "oracle"]
    );
    assert_eq!(acts[0]["act"]["noise"]["sigma"].as_f64(), Some(3.0));
    assert_eq!(acts[1]["act"]["noise"]["sigma"].as_f64(), Some(0.5));
    for act in acts {
        let rows = act["rows"].as_array().unwrap();
        for row in rows {
            for field in [
                "return_tcn",
                "return_noiseless",
                "action_error_noisy",
                "action_error_noiseless",
                "action_error_noisy_clamped",
            ] {
                let v = row[field].as_f64().unwrap_or(f64::NAN);
                assert!(v.is_finite(), "{}: {field} = {v}", row["name"]);
            }
        }
        // The expert matches itself exactly (batched inference has single inference's bits).
        assert_eq!(rows[0]["action_error_noisy"].as_f64(), Some(0.0));
        // The share of BC's bias removed: none for the expert, 0 for BC, 1 for the oracle.
        assert!(rows[0]["bias_removed"].is_null());
        assert_eq!(rows[1]["bias_removed"].as_f64(), Some(0.0));
        let oracle = rows.last().unwrap();
        assert!((oracle["bias_removed"].as_f64().unwrap() - 1.0).abs() < 1e-12);
        assert!(act["total_s"].as_f64().unwrap() > 0.0);
    }
    // The second act writes one episode of each policy under the noise, with the scene.
    assert!(acts[0]["watch"].as_array().unwrap().is_empty());
    let watch = acts[1]["watch"].as_array().unwrap();
    assert_eq!(watch.len(), 5);
    for (path, row) in watch.iter().zip(acts[1]["rows"].as_array().unwrap()) {
        let recording = causil::data::Recording::open(path.as_str().unwrap()).unwrap();
        assert!(recording.info.scene, "{path}");
        assert_eq!(recording.episodes.len(), 1, "{path}");
        assert_eq!(recording.info.noise.sigma, 0.5, "{path}");
        assert_eq!(
            recording.info.expert,
            row["name"].as_str().unwrap(),
            "{path}"
        );
    }
    assert!(report["total_s"].as_f64().unwrap() > 0.0);
}

/// `bench eval` runs the same episodes batched over the cores and one at a time: they are
/// the same episodes exactly (an observation's action has the same bits in any batch), here
/// with 12 episodes in lockstep.
#[test]
fn the_evaluation_benchmark_runs_the_same_episodes_both_ways() {
    let out = causil()
        .args([
            "bench",
            "eval",
            "--env",
            "lander",
            "--episodes",
            "12",
            "--json",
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
/// libtorch) on the same data in the same run: both sides of every ratio are measured
/// there, and the ratio is their quotient.
#[test]
fn the_training_benchmark_measures_its_peer_in_the_same_run() {
    let out = causil()
        .args([
            "bench",
            "train",
            "--episodes",
            "2",
            "--steps",
            "60",
            "--peer",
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
    let f = |v: &serde_json::Value| v.as_f64().unwrap();
    for (ours, peer, speedup) in [
        ("bc_ms", "bc_ms", "speedup_bc"),
        ("residuil_ms", "residuil_ms", "speedup_residuil"),
        (
            "doubil_stage2_ms",
            "doubil_stage2_ms",
            "speedup_doubil_stage2",
        ),
    ] {
        let (ours, peer, speedup) = (f(&r[ours]), f(&r["peer"][peer]), f(&r[speedup]));
        assert!(ours > 0.0 && peer > 0.0, "{r}");
        assert!((speedup - peer / ours).abs() < 1e-9 * speedup, "{r}");
    }
    assert!(
        r["peer"]["torch"].as_str().unwrap().starts_with("1.13"),
        "{r}"
    );
}

/// `expert bench --peer` runs Stable-Baselines3's SAC (the environment `scripts/setup.sh`
/// makes, on Debian's torch) after ours, with the same steps, in the same run; the ratio is
/// the quotient of the two rates; a robot Gymnasium has no peer for is refused before any
/// work. (A short budget, for time: 300 warm-up and 100 timed steps.)
#[test]
fn the_sac_benchmark_measures_stable_baselines3_in_the_same_run() {
    let python = concat!(env!("CARGO_MANIFEST_DIR"), "/.venv-peer/bin/python");
    let bench = |env: &str| {
        causil()
            .args([
                "expert", "bench", "--env", env, "--warmup", "300", "--steps", "100",
            ])
            .args([
                "--act-calls",
                "10",
                "--peer",
                "--peer-python",
                python,
                "--json",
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

fn lqg_data(dir: &std::path::Path) -> std::path::PathBuf {
    let data = dir.join("d.mcap");
    let out = causil()
        .args(["record", "--env", "lqg", "--episodes", "4", "-o"])
        .arg(&data)
        .output()
        .unwrap();
    assert!(out.status.success());
    data
}

/// A policy file's stored configuration re-runs to the same bytes (the training is
/// deterministic, and the configuration is all of it).
#[test]
fn config_from_reruns_a_stored_training_exactly() {
    let dir = tempfile::tempdir().unwrap();
    let data = lqg_data(dir.path());
    let first = dir.path().join("a.policy");
    let out = causil()
        .args([
            "train", "--algo", "doubil", "--steps", "300", "--lag", "1", "--data",
        ])
        .arg(&data)
        .arg("-o")
        .arg(&first)
        .output()
        .unwrap();
    assert_ok(&out);
    let again = dir.path().join("b.policy");
    let out = causil()
        .args(["train", "--config-from"])
        .arg(&first)
        .arg("--data")
        .arg(&data)
        .arg("-o")
        .arg(&again)
        .output()
        .unwrap();
    assert_ok(&out);
    assert_eq!(
        std::fs::read(&first).unwrap(),
        std::fs::read(&again).unwrap()
    );
}

/// Without a terminal (a SLURM log), long work prints plain progress lines; an old flag
/// spelling still works, with a warning.
#[test]
fn progress_without_a_terminal_and_old_spellings() {
    let dir = tempfile::tempdir().unwrap();
    let data = lqg_data(dir.path());
    let out = causil()
        .args([
            "train",
            "--algo",
            "bc",
            "--steps",
            "12000",
            "--patience",
            "0",
        ])
        .args(["--horizon", "1", "--data"])
        .arg(&data)
        .arg("-o")
        .arg(dir.path().join("p.policy"))
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{err}");
    assert!(
        err.contains("`causil train --horizon` is now `--lag`"),
        "{err}"
    );
    let lines: Vec<&str> = err.lines().filter(|l| l.contains("/12000")).collect();
    assert!(!lines.is_empty(), "no plain progress line: {err}");
    assert!(lines.last().unwrap().contains("12000/12000"), "{err}");
}

/// `eval --json`: objects per noise setting, each episode's return, and the TCN noise of
/// the policy's own training data unless --sigma is given.
#[test]
fn eval_json_names_its_noise_and_every_episode() {
    let dir = tempfile::tempdir().unwrap();
    let data = dir.path().join("d.mcap");
    let out = causil()
        .args([
            "record",
            "--env",
            "lqg",
            "--episodes",
            "3",
            "--sigma",
            "0.3",
            "-o",
        ])
        .arg(&data)
        .output()
        .unwrap();
    assert!(out.status.success());
    let policy = dir.path().join("p.policy");
    let out = causil()
        .args(["train", "--algo", "bc", "--steps", "100", "--data"])
        .arg(&data)
        .arg("-o")
        .arg(&policy)
        .output()
        .unwrap();
    assert!(out.status.success());
    let eval = |extra: &[&str]| -> serde_json::Value {
        let out = causil()
            .args(["eval", "--episodes", "3", "--json", "--policy"])
            .arg(&policy)
            .args(extra)
            .output()
            .unwrap();
        assert_ok(&out);
        serde_json::from_slice(&out.stdout).unwrap()
    };
    let r = eval(&[]);
    assert_eq!(r["tcn"]["noise"]["sigma"], 0.3);
    assert_eq!(r["tcn"]["noise_from"], "policy");
    let episodes = r["noiseless"]["per_episode"].as_array().unwrap();
    assert_eq!(episodes.len(), 3);
    assert!(episodes.iter().all(|e| e["return"].is_f64()));
    let watched = dir.path().join("watch.mcap");
    let r = eval(&["--sigma", "2", "--record-to", watched.to_str().unwrap()]);
    assert_eq!(r["tcn"]["noise"]["sigma"], 2.0);
    assert_eq!(r["tcn"]["noise_from"], "policy");
    assert_eq!(r["tcn"]["flags"], serde_json::json!(["--sigma"]));
    // --record-to: the policy's episodes under that noise, with the scene topic.
    let recording = causil::data::Recording::open(&watched).unwrap();
    assert!(recording.info.scene);
    assert_eq!(recording.info.noise.sigma, 2.0);
    assert_eq!(recording.episodes.len(), 3);
    assert_eq!(recording.info.expert, policy.display().to_string());
    let policy_bytes = std::fs::read(&policy).unwrap();
    assert_eq!(
        recording.info.expert_hash,
        causil::files::short_hash(&policy_bytes)
    );
    // The recorded episodes are the evaluated ones: under TCN here, without noise with
    // --noise none (each episode's return to the bit).
    let returns = |results: &serde_json::Value| -> Vec<f64> {
        results["per_episode"]
            .as_array()
            .unwrap()
            .iter()
            .map(|e| e["return"].as_f64().unwrap())
            .collect()
    };
    let recorded = |path: &std::path::Path| -> Vec<f64> {
        let recording = causil::data::Recording::open(path).unwrap();
        recording.episodes.iter().map(|e| e.summary.ret()).collect()
    };
    assert_eq!(recorded(&watched), returns(&r["tcn"]["results"]));
    let clean = dir.path().join("clean.mcap");
    let r = eval(&["--noise", "none", "--record-to", clean.to_str().unwrap()]);
    assert_eq!(recorded(&clean), returns(&r["noiseless"]));
    let info = causil::data::Recording::open(&clean).unwrap().info;
    assert_eq!(info.noise, causil::env::noise::NoiseConfig::none());
}

/// A binary moved away from the source tree (as `cargo install` leaves it) still has its
/// experts and models, run from an unrelated directory; the recording names the expert
/// relative to the project, with no path of this machine.
#[test]
fn a_moved_binary_records_with_its_shipped_expert() {
    let dir = tempfile::tempdir().unwrap();
    let bin = dir.path().join("bin/causil");
    std::fs::create_dir_all(bin.parent().unwrap()).unwrap();
    std::fs::copy(env!("CARGO_BIN_EXE_causil"), &bin).unwrap();
    let elsewhere = dir.path().join("elsewhere");
    std::fs::create_dir_all(&elsewhere).unwrap();
    let out = Command::new(&bin)
        .args([
            "record",
            "--env",
            "half-cheetah",
            "--episodes",
            "1",
            "-o",
            "x.mcap",
        ])
        .current_dir(&elsewhere)
        .output()
        .unwrap();
    assert_ok(&out);
    let recording = causil::data::Recording::open(elsewhere.join("x.mcap")).unwrap();
    assert_eq!(recording.info.expert, "models/experts/half-cheetah.policy");
    let training = recording.info.expert_training.unwrap();
    assert!(training.starts_with("sac without noise"), "{training}");
}

/// `--expert` takes a shipped expert's name, from any directory; a recording names its
/// file relative to the project, its hash and how it was trained.
#[test]
fn record_takes_a_shipped_expert_by_name() {
    let dir = tempfile::tempdir().unwrap();
    let record = |expert: &str| {
        Command::new(env!("CARGO_BIN_EXE_causil"))
            .args([
                "record",
                "--env",
                "ant",
                "--episodes",
                "1",
                "--expert",
                expert,
            ])
            .args(["--sigma", "2", "-o", "x.mcap", "--force"])
            .current_dir(dir.path())
            .output()
            .unwrap()
    };
    let out = record("ant-tcn2");
    assert_ok(&out);
    let recording = causil::data::Recording::open(dir.path().join("x.mcap")).unwrap();
    assert_eq!(recording.info.expert, "models/experts/ant-tcn2.policy");
    let shipped = causil::policy::experts::SHIPPED
        .iter()
        .find(|s| s.name == "ant-tcn2");
    let hash = causil::files::short_hash(shipped.unwrap().bytes);
    assert_eq!(recording.info.expert_hash, hash);
    let training = recording.info.expert_training.unwrap();
    assert!(training.starts_with("sac under TCN sigma 2"), "{training}");
    // A name that is no shipped expert is a file, which must exist; a robot's expert
    // does not drive another robot.
    for (name, says) in [("ant-tcn3", "ant-tcn3"), ("half-cheetah", "half-cheetah")] {
        let out = record(name);
        assert!(!out.status.success());
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert!(stderr.contains(says), "{stderr}");
    }
}

/// `--noise-weights` reaches the recorded noise: the reference lander's weights (0.1 on
/// the newest draw, 8 on the older) give variance (0.01 + 64) sigma^2 and a lag-1
/// correlation of 0.8 / 64.01 = 0.0125 where the plain sum's is 0.5. 20 LQG episodes x
/// 200 steps: the variance's relative s.e. is about sqrt(2 / 4000) = 0.022 (band 0.1) and
/// the correlation's about 0.016 (band 0.08, still far from 0.5). The recording and `eval`
/// name the weights; malformed weights are refused.
#[test]
fn noise_weights_shape_the_recorded_noise() {
    let dir = tempfile::tempdir().unwrap();
    let data = dir.path().join("w.mcap");
    let record = |weights: &str| {
        causil()
            .args([
                "record",
                "--env",
                "lqg",
                "--episodes",
                "20",
                "--sigma",
                "0.3",
            ])
            .args(["--noise-weights", weights, "-o"])
            .arg(&data)
            .output()
            .unwrap()
    };
    for bad in ["1", "0.1,8,1", "-1,2", "x,1"] {
        let out = record(bad);
        assert_eq!(out.status.code(), Some(2), "{bad}");
        assert!(String::from_utf8_lossy(&out.stderr).contains("--noise-weights"));
    }
    let out = record("0.1,8");
    assert_ok(&out);
    let recording = causil::data::Recording::open(&data).unwrap();
    assert_eq!(recording.info.noise.weights, [0.1, 8.0]);
    let (mut xx, mut xy, mut n) = (0.0, 0.0, 0.0);
    for episode in &recording.episodes {
        let noise: Vec<f64> = episode.steps.iter().map(|s| s.noise[0]).collect();
        xx += noise.iter().map(|x| x * x).sum::<f64>();
        xy += noise.windows(2).map(|w| w[0] * w[1]).sum::<f64>();
        n += noise.len() as f64;
    }
    let expected = (0.01 + 64.0) * 0.09;
    assert!((xx / n / expected - 1.0).abs() < 0.1, "variance {}", xx / n);
    assert!(
        (xy / xx - 0.0125).abs() < 0.08,
        "lag-1 correlation {}",
        xy / xx
    );
    let out = causil().arg("inspect").arg(&data).output().unwrap();
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(
        text.contains("weights 0.1 (newest) and 8 (older)"),
        "{text}"
    );
}

/// `plot --log` draws a training log's curves: one PNG and one SVG per logged number, a
/// line per stage; a file that is not a log is refused naming it.
#[test]
fn plot_log_draws_a_training_logs_curves() {
    let dir = tempfile::tempdir().unwrap();
    let data = dir.path().join("d.mcap");
    let out = causil()
        .args(["record", "--env", "lqg", "--episodes", "4", "-o"])
        .arg(&data)
        .output()
        .unwrap();
    assert_ok(&out);
    let policy = dir.path().join("p.policy");
    let out = causil()
        .args(["train", "--algo", "doubil", "--steps", "200", "--data"])
        .arg(&data)
        .arg("-o")
        .arg(&policy)
        .output()
        .unwrap();
    assert_ok(&out);
    let figures = dir.path().join("curves");
    let out = causil()
        .args(["plot", "--json", "--log"])
        .arg(dir.path().join("p.policy.log.jsonl"))
        .arg("-o")
        .arg(&figures)
        .output()
        .unwrap();
    assert_ok(&out);
    let r: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let files: Vec<&str> = r["files"]
        .as_array()
        .unwrap()
        .iter()
        .map(|f| f.as_str().unwrap())
        .collect();
    for field in ["val_expert_mse", "val_objective", "train_loss"] {
        for ext in ["png", "svg"] {
            let path = figures.join(format!("p-policy-{field}.{ext}"));
            assert!(files.contains(&path.to_str().unwrap()), "{files:?}");
            assert!(std::fs::metadata(&path).unwrap().len() > 1000, "{path:?}");
        }
    }
    let svg = std::fs::read_to_string(figures.join("p-policy-val_expert_mse.svg")).unwrap();
    assert!(svg.contains("doubil-stage1") && svg.contains("doubil-stage2"));
    let out = causil()
        .args(["plot", "--log"])
        .arg(&data)
        .arg("-o")
        .arg(&figures)
        .output()
        .unwrap();
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("d.mcap") && err.contains("not"), "{err}");
}
