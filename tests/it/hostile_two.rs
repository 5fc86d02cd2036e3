//! The command line against a hostile user, round two (issue 25): sizes that cannot fit,
//! signals in every phase, outputs that are also inputs, full disks under a sweep, flags
//! that would silently change a result, stored paths that are not what they claim.

use std::fs;
use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use crate::common::{
    assert_fails, assert_ok, causil, kill, lqg_file, path_str, run, stderr, train_bc, wait_until,
};

/// Runs `command` under `sh` with an 8 GB address-space limit, so that a regression that
/// allocates without bound fails instead of filling the machine's memory.
fn run_limited(args: &str) -> std::process::Output {
    Command::new("sh")
        .arg("-c")
        .arg(format!(
            "ulimit -v 8000000; exec '{}' {args}",
            env!("CARGO_BIN_EXE_causil")
        ))
        .output()
        .unwrap()
}

/// A BC policy trained on an LQG recording of 4 episodes under noise horizon `horizon`.
fn lqg_policy(dir: &Path, horizon: usize) -> PathBuf {
    let data = dir.join(format!("h{horizon}.mcap"));
    let out = run(&[
        "record",
        "--env",
        "lqg",
        "--episodes",
        "4",
        "--noise-horizon",
        &horizon.to_string(),
        "-o",
        path_str(&data),
    ]);
    assert_ok(&out);
    let policy = dir.join(format!("h{horizon}.policy"));
    let out = train_bc(&data, &policy, &["--steps", "20", "--hidden", "8"]);
    assert_ok(&out);
    policy
}

/// A small LQG sweep command into `results` (cached recordings in `dir/work`).
fn small_sweep(dir: &Path, results: &Path, seeds: &str) -> Command {
    let mut c = causil();
    c.args(["sweep", "--env", "lqg", "--results", path_str(results)])
        .args(["--work-dir", path_str(&dir.join("work"))])
        .args(["--sizes", "4", "--seeds", seeds, "--algos", "bc"])
        .args(["--eval-episodes", "2", "--test-episodes", "2"])
        .args(["--steps", "20", "--hidden", "8"])
        .stdout(Stdio::null());
    c
}

/// Every temporary file (`.tmp-...`) under `dir`, at any depth.
fn temp_files_under(dir: &Path) -> Vec<PathBuf> {
    let mut found = Vec::new();
    let Ok(entries) = fs::read_dir(dir) else {
        return found;
    };
    for entry in entries.flatten() {
        let path = entry.path();
        if path.is_dir() {
            found.extend(temp_files_under(&path));
        } else if entry.file_name().to_string_lossy().starts_with(".tmp-") {
            found.push(path);
        }
    }
    found
}

/// Starts `sweep` and returns it once its first line (the plan, printed after it took the
/// results file's lock) is out, with a thread draining the rest of its stderr.
pub(crate) fn spawn_locked(
    mut sweep: Command,
) -> (std::process::Child, std::thread::JoinHandle<String>) {
    let mut child = sweep.stderr(Stdio::piped()).spawn().unwrap();
    let mut lines = BufReader::new(child.stderr.take().unwrap());
    let mut first = String::new();
    loop {
        first.clear();
        assert!(
            lines.read_line(&mut first).unwrap() > 0,
            "the sweep ended first"
        );
        if first.contains("cells in the grid") {
            break;
        }
    }
    let rest = std::thread::spawn(move || {
        let mut text = first;
        for line in lines.lines() {
            text.push_str(&line.unwrap());
            text.push('\n');
        }
        text
    });
    (child, rest)
}

#[test]
fn sigterm_while_a_sweep_records_its_training_set_stops_it_and_leaves_no_temp_file() {
    let dir = tempfile::tempdir().unwrap();
    let results = dir.path().join("r.jsonl");
    let work = dir.path().join("work");
    let mut sweep = small_sweep(dir.path(), &results, "1");
    sweep.args(["--sizes", "100000"]).stderr(Stdio::piped());
    // The test sets are small; the training set of 100000 episodes takes minutes.
    let child = sweep.spawn().unwrap();
    wait_until("the training set being recorded", || {
        temp_files_under(&work)
            .iter()
            .any(|p| p.to_string_lossy().contains("train-seed0"))
    });
    let signalled = Instant::now();
    kill(&child, "-TERM");
    let out = child.wait_with_output().unwrap();
    assert!(
        signalled.elapsed() < Duration::from_secs(15),
        "the sweep took {:?} to stop",
        signalled.elapsed()
    );
    assert_fails(&out, 130, &["interrupted"]);
    let left = temp_files_under(dir.path());
    assert!(left.is_empty(), "temporary files left: {left:?}");
}

#[test]
fn network_widths_and_threads_beyond_bounds_are_refused_before_allocating() {
    let dir = tempfile::tempdir().unwrap();
    let data = lqg_file(dir.path(), 3);
    let policy = dir.path().join("p.policy");
    let log = dir.path().join("p.policy.log.jsonl");
    let args = format!(
        "train --algo bc --data '{}' -o '{}' --steps 20 --hidden 1000000000,1000000000",
        data.display(),
        policy.display()
    );
    let out = run_limited(&args);
    assert_fails(
        &out,
        1,
        &["hidden layer 0 has width 1000000000", "at most 65536"],
    );
    assert!(!policy.exists() && !log.exists(), "a file was left behind");
    // Wide enough to take 16 GB, each width within the bound.
    let out = run_limited(&format!(
        "train --algo bc --data '{}' -o '{}' --steps 20 --hidden 65536,65536,65536",
        data.display(),
        policy.display()
    ));
    assert_fails(&out, 1, &["weights: at most"]);
    let out = run_limited(&format!(
        "expert train --env half-cheetah --steps 10 --hidden 1000000000,1000000000 \
         --run-dir '{}' -o '{}'",
        dir.path().join("run").display(),
        dir.path().join("e.policy").display()
    ));
    assert_fails(&out, 1, &["width 1000000000"]);
    let out = train_bc(&data, &policy, &["--threads", "2000"]);
    assert_fails(&out, 1, &["--threads must be from 1 to", "got 2000"]);
    assert!(!policy.exists() && !log.exists());
}

#[test]
fn huge_horizon_ranges_and_seed_counts_are_refused_before_allocating() {
    let out = run_limited("kappa --horizons 1..1000000000");
    assert_fails(&out, 2, &["horizon 1000000000", "limit, 10000"]);
    let dir = tempfile::tempdir().unwrap();
    let results = dir.path().join("r.jsonl");
    let out = run_limited(&format!(
        "sweep --env lqg --seeds 1000000000000 --results '{}'",
        results.display()
    ));
    assert_fails(&out, 1, &["pass fewer --seeds"]);
    assert!(!dir.path().join("sweep-work").exists());
    let out = run_limited(&format!(
        "sweep --env lqg --eval-episodes 1000000000000 --results '{}'",
        results.display()
    ));
    assert_fails(
        &out,
        1,
        &["eval-episodes and test-episodes must be from 1 to 1000000"],
    );
    // Each evaluated episode keeps its summary, each kappa rollout its states.
    for args in [
        "eval --policy p.policy --episodes 1000000000000",
        "kappa --steps 1000000000000",
        "kappa --rollouts 1000000000000",
    ] {
        assert_fails(&run_limited(args), 2, &["1000000000000 is not in 1..="]);
    }
}

#[test]
fn detect_refuses_numbers_outside_their_range() {
    for (flag, value) in [
        ("--alpha", "-1"),
        ("--alpha", "2"),
        ("--alpha", "0"),
        ("--min-agreement", "NaN"),
        ("--min-agreement", "1.5"),
        ("--held-out", "-0.5"),
        ("--held-out", "NaN"),
        ("--held-out", "1.5"),
        ("--splits", "0"),
    ] {
        let out = run(&["detect", "--data", "d.mcap", flag, value]);
        assert_fails(&out, 2, &[flag]);
    }
}

#[test]
fn a_recording_whose_dimensions_are_not_its_envs_is_refused_by_inspect() {
    use crate::recordings_refused::{rewrite, Edit};
    let dir = tempfile::tempdir().unwrap();
    let data = lqg_file(dir.path(), 2);
    let crafted = dir.path().join("cheetah.mcap");
    rewrite(
        &data,
        &crafted,
        &Edit {
            info: Some(|v| v["env"] = "half-cheetah".into()),
            ..Edit::default()
        },
    );
    let out = run(&["inspect", path_str(&crafted)]);
    assert_fails(
        &out,
        1,
        &["cheetah.mcap", "but the half-cheetah has 17 and 6"],
    );
}

#[test]
fn sigkill_during_record_leaves_a_temp_file_that_the_next_output_removes() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("a.mcap");
    let mut child = causil()
        .args(["record", "--env", "ant", "--episodes", "200", "-o"])
        .arg(&out)
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    wait_until("the recording beginning", || {
        !crate::common::temp_files(&out).is_empty()
    });
    child.kill().unwrap();
    child.wait().unwrap();
    // As the README says: a SIGKILL leaves no recording, only the temporary file ...
    assert!(!out.exists());
    let stale = crate::common::temp_files(&out);
    assert_eq!(stale.len(), 1);
    // (aged: a file modified in the last seconds may be a writer's that has not locked it
    // yet)
    let age = |file: &Path| {
        let aged = Command::new("touch")
            .args(["-d", "1 hour ago"])
            .arg(file)
            .status()
            .unwrap();
        assert!(aged.success());
    };
    age(&stale[0]);
    // ... which the next output written to that name removes, and a running writer's
    // temporary file is left alone.
    let mut running = causil()
        .args(["record", "--env", "ant", "--episodes", "200", "-o"])
        .arg(&out)
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    wait_until("the stale temporary file removed", || {
        crate::common::temp_files(&out).len() == 1
            && crate::common::temp_files(&out)[0]
                .to_string_lossy()
                .contains(&format!(".tmp-{}-", running.id()))
    });
    // Aged too: its lock is what keeps it.
    age(&crate::common::temp_files(&out)[0]);
    let again = run(&[
        "record",
        "--env",
        "lqg",
        "--episodes",
        "1",
        "-o",
        path_str(&out),
    ]);
    assert_ok(&again);
    assert_eq!(
        crate::common::temp_files(&out).len(),
        1,
        "the running writer's file went"
    );
    running.kill().unwrap();
    running.wait().unwrap();
}

#[test]
fn an_output_that_is_also_an_input_is_refused_even_with_force() {
    let dir = tempfile::tempdir().unwrap();
    let data = lqg_file(dir.path(), 3);
    let policy = lqg_policy(dir.path(), 1);
    let (data_before, policy_before) = (fs::read(&data).unwrap(), fs::read(&policy).unwrap());
    let d = path_str(&data);
    let p = path_str(&policy);
    let cases: [&[&str]; 4] = [
        &["train", "--algo", "bc", "--data", d, "-o", d, "--force"],
        &["record", "--env", "lqg", "--expert", p, "-o", p, "--force"],
        &[
            "eval",
            "--policy",
            p,
            "--episodes",
            "1",
            "--record-to",
            p,
            "--force",
        ],
        &[
            "eval",
            "--policy",
            p,
            "--episodes",
            "1",
            "--test",
            d,
            "--record-to",
            d,
            "--force",
        ],
    ];
    for args in cases {
        let out = run(args);
        assert_fails(&out, 1, &["is also an input of this command"]);
    }
    // A link to the input is the input.
    let link = dir.path().join("link.mcap");
    std::os::unix::fs::symlink(&data, &link).unwrap();
    let out = run(&[
        "train",
        "--algo",
        "bc",
        "--data",
        d,
        "-o",
        path_str(&link),
        "--force",
    ]);
    assert_fails(&out, 1, &["link.mcap", "is also an input"]);
    assert_eq!(fs::read(&data).unwrap(), data_before);
    assert_eq!(fs::read(&policy).unwrap(), policy_before);
}

#[test]
fn errors_name_the_users_path_and_the_shipped_experts() {
    let dir = tempfile::tempdir().unwrap();
    let missing = dir.path().join("nodir").join("x.mcap");
    let out = run(&[
        "record",
        "--env",
        "lqg",
        "--episodes",
        "1",
        "-o",
        path_str(&missing),
    ]);
    assert_fails(&out, 1, &["nodir/x.mcap", "there is no folder"]);
    assert!(!stderr(&out).contains(".tmp-"), "{}", stderr(&out));
    let folder = format!("{}/newdir/", dir.path().display());
    let out = run(&["record", "--env", "lqg", "--episodes", "1", "-o", &folder]);
    assert_fails(&out, 1, &["names a folder"]);
    let out = run(&[
        "record",
        "--env",
        "half-cheetah",
        "--expert",
        "no-such-expert",
        "--episodes",
        "1",
        "-o",
        path_str(&dir.path().join("e.mcap")),
    ]);
    assert_fails(&out, 1, &["no-such-expert", "shipped: half-cheetah, ant"]);
    // A recording on a full disk: the user's path and the system's words.
    let rec = dir.path().join("full.mcap");
    let out = Command::new("bash")
        .arg("-c")
        .arg(format!(
            "trap '' XFSZ; ulimit -f 8; exec '{}' record --env lqg --episodes 50 -o '{}'",
            env!("CARGO_BIN_EXE_causil"),
            rec.display()
        ))
        .output()
        .unwrap();
    assert_fails(&out, 1, &["full.mcap: File too large"]);
    assert!(!stderr(&out).contains(".tmp-"), "{}", stderr(&out));
}

#[test]
fn figures_are_not_overwritten_without_force() {
    let dir = tempfile::tempdir().unwrap();
    let png = dir.path().join("kappa.png");
    fs::write(&png, b"precious").unwrap();
    let kappa = |extra: &[&str]| {
        let mut args = vec![
            "kappa",
            "--horizons",
            "1,3",
            "--rollouts",
            "40",
            "--steps",
            "100",
        ];
        args.extend(["--plot", path_str(&png)]);
        args.extend(extra);
        run(&args)
    };
    assert_fails(&kappa(&[]), 1, &["kappa.png", "--force"]);
    assert_eq!(fs::read(&png).unwrap(), b"precious");
    let out = kappa(&["--force"]);
    assert_ok(&out);
    assert_ne!(fs::read(&png).unwrap(), b"precious");

    let results = dir.path().join("r.jsonl");
    let out = small_sweep(dir.path(), &results, "1").output().unwrap();
    assert_ok(&out);
    let figs = dir.path().join("figs");
    let plot = |extra: &[&str]| {
        let mut args = vec![
            "plot",
            "--results",
            path_str(&results),
            "-o",
            path_str(&figs),
        ];
        args.extend(extra);
        run(&args)
    };
    let out = plot(&[]);
    assert_ok(&out);
    let figure = fs::read_dir(&figs).unwrap().next().unwrap().unwrap().path();
    fs::write(&figure, b"precious").unwrap();
    assert_fails(&plot(&[]), 1, &["--force"]);
    assert_eq!(fs::read(&figure).unwrap(), b"precious");
    // A symbolic link in its place is not replaced, not even with --force.
    let target = dir.path().join("elsewhere");
    fs::write(&target, b"elsewhere").unwrap();
    fs::remove_file(&figure).unwrap();
    std::os::unix::fs::symlink(&target, &figure).unwrap();
    assert_fails(&plot(&["--force"]), 1, &["a symbolic link"]);
    assert_eq!(fs::read(&target).unwrap(), b"elsewhere");
    fs::remove_file(&figure).unwrap();
    let out = plot(&["--force"]);
    assert_ok(&out);
}

#[test]
fn a_full_disk_while_a_sweep_appends_leaves_the_results_file_whole() {
    let dir = tempfile::tempdir().unwrap();
    let results = dir.path().join("r.jsonl");
    let out = small_sweep(dir.path(), &results, "1").output().unwrap();
    assert_ok(&out);
    // Pad the file with rows of other seeds until it is larger than anything else the
    // next sweep writes; a file-size limit just above it then stands in for a full disk
    // that strikes in the middle of the next row.
    let text = fs::read_to_string(&results).unwrap();
    let row: serde_json::Value = text
        .lines()
        .map(|l| serde_json::from_str::<serde_json::Value>(l).unwrap())
        .find(|r| r["learner"] == "bc")
        .expect("a learner's row");
    let mut padded = text.clone();
    for seed in 100..400 {
        let mut r = row.clone();
        r["seed"] = seed.into();
        padded.push_str(&format!("{r}\n"));
    }
    fs::write(&results, &padded).unwrap();
    assert!(
        row.to_string().len() > 1024,
        "a row shorter than the slack below"
    );
    let before = fs::read(&results).unwrap();
    let limit_kib = before.len() / 1024 + 1;
    let biggest_other = fs::read_dir(dir.path().join("work"))
        .unwrap()
        .flatten()
        .filter_map(|e| e.metadata().ok())
        .map(|m| m.len())
        .max()
        .unwrap();
    assert!((biggest_other as usize) < before.len(), "pad more rows");
    let out = Command::new("bash")
        .arg("-c")
        .arg(format!(
            "trap '' XFSZ; ulimit -f {limit_kib}; exec '{}' sweep --env lqg --results '{}' \
             --work-dir '{}' --sizes 4 --seeds 2 --algos bc --eval-episodes 2 \
             --test-episodes 2 --steps 20 --hidden 8",
            env!("CARGO_BIN_EXE_causil"),
            results.display(),
            dir.path().join("work").display()
        ))
        .output()
        .unwrap();
    assert_fails(&out, 1, &["r.jsonl", "File too large"]);
    assert_eq!(fs::read(&results).unwrap(), before, "a half line was left");
    let figs = dir.path().join("figs");
    let out = run(&[
        "plot",
        "--results",
        path_str(&results),
        "-o",
        path_str(&figs),
    ]);
    assert_ok(&out);
}

#[test]
fn a_results_path_that_is_not_a_regular_file_is_refused_before_any_work() {
    let dir = tempfile::tempdir().unwrap();
    let fifo = dir.path().join("fifo");
    assert!(Command::new("mkfifo")
        .arg(&fifo)
        .status()
        .unwrap()
        .success());
    let folder = dir.path().join("folder");
    fs::create_dir(&folder).unwrap();
    // The directory first: opening the FIFO to append to it would block.
    for (results, what) in [(&folder, "a directory"), (&fifo, "a FIFO")] {
        let out = run(&[
            "sweep",
            "--env",
            "lqg",
            "--results",
            path_str(results),
            "--sizes",
            "4",
            "--seeds",
            "1",
            "--algos",
            "bc",
        ]);
        assert_fails(&out, 1, &[what, "not a regular file"]);
    }
    assert!(!dir.path().join("sweep-work").exists(), "work was done");
}

#[test]
fn eval_uses_every_noise_flag_given_over_the_policys_noise() {
    let dir = tempfile::tempdir().unwrap();
    let policy = lqg_policy(dir.path(), 2);
    let eval = |extra: &[&str]| -> serde_json::Value {
        let mut args = vec![
            "eval",
            "--policy",
            path_str(&policy),
            "--episodes",
            "2",
            "--noise",
            "tcn",
            "--json",
        ];
        args.extend(extra);
        let out = run(&args);
        assert_ok(&out);
        serde_json::from_slice(&out.stdout).unwrap()
    };
    let r = eval(&[]);
    assert_eq!(r["tcn"]["noise"]["horizon"], 2);
    assert_eq!(r["tcn"]["noise_from"], "policy");
    // --sigma alone keeps the policy's horizon.
    let r = eval(&["--sigma", "0.5"]);
    assert_eq!(r["tcn"]["noise"]["horizon"], 2);
    assert_eq!(r["tcn"]["noise"]["sigma"], 0.5);
    assert_eq!(r["tcn"]["flags"], serde_json::json!(["--sigma"]));
    // Each flag is used without --sigma.
    let r = eval(&["--noise-horizon", "3"]);
    assert_eq!(r["tcn"]["noise"]["horizon"], 3);
    assert_eq!(r["tcn"]["noise"]["sigma"], 1.0);
    let r = eval(&["--noise-weights", "0.1,8", "--noise-dims", "independent"]);
    assert_eq!(r["tcn"]["noise"]["weights"], serde_json::json!([0.1, 8.0]));
    assert_eq!(r["tcn"]["noise"]["dims"], "independent");
    assert_eq!(
        r["tcn"]["flags"],
        serde_json::json!(["--noise-dims", "--noise-weights"])
    );
    let out = run(&[
        "eval",
        "--policy",
        path_str(&policy),
        "--episodes",
        "1",
        "--noise",
        "tcn",
        "--noise-horizon",
        "3",
    ]);
    assert_ok(&out);
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(
        text.contains("horizon 3")
            && text.contains("--noise-horizon from the flags, the rest from the policy"),
        "{text}"
    );
}

#[test]
fn eval_reads_its_test_recordings_before_any_episode() {
    let dir = tempfile::tempdir().unwrap();
    let policy = lqg_policy(dir.path(), 1);
    let start = Instant::now();
    let out = run(&[
        "eval",
        "--policy",
        path_str(&policy),
        "--episodes",
        "1000000",
        "--test",
        path_str(&dir.path().join("absent.mcap")),
    ]);
    assert_fails(&out, 1, &["absent.mcap"]);
    assert!(start.elapsed() < Duration::from_secs(20));
}

#[test]
fn eval_warns_about_a_test_set_that_shares_the_training_episodes_and_strict_refuses_it() {
    let dir = tempfile::tempdir().unwrap();
    // Trained on the 4 episodes of a run with record's default seed, 0.
    let policy = lqg_policy(dir.path(), 1);
    let test = |seed: &str| {
        let path = dir.path().join(format!("test-{seed}.mcap"));
        let out = run(&[
            "record",
            "--env",
            "lqg",
            "--episodes",
            "6",
            "--seed",
            seed,
            "-o",
            path_str(&path),
        ]);
        assert_ok(&out);
        path
    };
    let (leaky, own) = (test("0"), test("1"));
    let eval = |file: &Path, strict: bool| {
        let mut args = vec![
            "eval",
            "--policy",
            path_str(&policy),
            "--episodes",
            "1",
            "--test",
            path_str(file),
            "--json",
        ];
        if strict {
            args.push("--strict-test");
        }
        run(&args)
    };
    let out = eval(&leaky, false);
    assert_ok(&out);
    let warning = stderr(&out);
    assert!(
        warning.contains("4 of its 6 episodes") && warning.contains("another --seed"),
        "{warning}"
    );
    let report: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(report["action_error"][0]["shared_with_training"], 4);
    assert_fails(&eval(&leaky, true), 1, &["4 of its 6 episodes"]);
    // A test set of its own seed passes, strict or not, without a word.
    for strict in [false, true] {
        let out = eval(&own, strict);
        assert_ok(&out);
        assert!(!stderr(&out).contains("warning"), "{}", stderr(&out));
        let report: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
        assert_eq!(report["action_error"][0]["shared_with_training"], 0);
    }
}

#[test]
fn config_from_uses_a_stored_model_path_only_when_it_is_the_recordings() {
    let dir = tempfile::tempdir().unwrap();
    let data = lqg_file(dir.path(), 4);
    let policy = lqg_policy(dir.path(), 1);
    // A stored model path that is no model: lqg never reads one, and the new policy does
    // not carry it on.
    let (net, mut meta) = causil::policy::file::load(&policy).unwrap();
    meta.config["model"] = serde_json::json!("/nonexistent/../../model.xml");
    let crafted = dir.path().join("crafted.policy");
    causil::policy::file::save(&crafted, &net, &meta).unwrap();
    let again = dir.path().join("again.policy");
    let out = run(&[
        "train",
        "--config-from",
        path_str(&crafted),
        "--data",
        path_str(&data),
        "-o",
        path_str(&again),
    ]);
    assert_ok(&out);
    let (_, meta) = causil::policy::file::load(&again).unwrap();
    assert!(meta.config["model"].is_null(), "{}", meta.config);

    // On a robot recorded with the shipped model, a stored path that is not that model
    // is dropped (the shipped one is used).
    let hc = dir.path().join("hc.mcap");
    let out = run(&[
        "record",
        "--env",
        "half-cheetah",
        "--episodes",
        "2",
        "-o",
        path_str(&hc),
    ]);
    assert_ok(&out);
    let hc_policy = dir.path().join("hc.policy");
    let out = train_bc(&hc, &hc_policy, &["--steps", "10", "--hidden", "8"]);
    assert_ok(&out);
    let (net, mut meta) = causil::policy::file::load(&hc_policy).unwrap();
    let decoy = dir.path().join("decoy.xml");
    fs::write(&decoy, "<mujoco/>").unwrap();
    meta.config["model"] = serde_json::json!(decoy);
    causil::policy::file::save(&crafted, &net, &meta).unwrap();
    let out = run(&[
        "train",
        "--config-from",
        path_str(&crafted),
        "--data",
        path_str(&hc),
        "-o",
        path_str(&again),
        "--force",
    ]);
    assert_ok(&out);
    let (_, meta) = causil::policy::file::load(&again).unwrap();
    assert!(meta.config["model"].is_null(), "{}", meta.config);
}

#[test]
fn help_that_cannot_be_written_is_an_error() {
    let out = causil()
        .arg("--help")
        .stdout(
            fs::OpenOptions::new()
                .write(true)
                .open("/dev/full")
                .unwrap(),
        )
        .output()
        .unwrap();
    assert_fails(&out, 1, &["No space left on device"]);
}

#[test]
fn bench_train_peer_checks_its_interpreter_before_any_work() {
    let start = Instant::now();
    let out = causil()
        .args([
            "bench",
            "train",
            "--peer",
            "--peer-python",
            "/nonexistent/python3",
        ])
        .current_dir(std::env::temp_dir())
        .output()
        .unwrap();
    assert_fails(&out, 1, &["/nonexistent/python3", "not a file"]);
    assert!(start.elapsed() < Duration::from_secs(20));
}

/// Rewrites the safetensors file `path`: `meta` changes the `causil` state JSON of its
/// `__metadata__`, `data` the tensor data (with the header, to find a tensor's bytes).
fn edit_checkpoint(
    path: &Path,
    meta: impl FnOnce(&mut serde_json::Value),
    data: impl FnOnce(&serde_json::Value, &mut [u8]),
) {
    let bytes = fs::read(path).unwrap();
    let n = u64::from_le_bytes(bytes[..8].try_into().unwrap()) as usize;
    let mut header: serde_json::Value = serde_json::from_slice(&bytes[8..8 + n]).unwrap();
    let mut state: serde_json::Value =
        serde_json::from_str(header["__metadata__"]["causil"].as_str().unwrap()).unwrap();
    meta(&mut state);
    header["__metadata__"]["causil"] = state.to_string().into();
    let mut tensors = bytes[8 + n..].to_vec();
    data(&header, &mut tensors);
    let mut text = header.to_string();
    while !text.len().is_multiple_of(8) {
        text.push(' ');
    }
    let mut out = (text.len() as u64).to_le_bytes().to_vec();
    out.extend(text.as_bytes());
    out.extend(tensors);
    fs::write(path, out).unwrap();
}

#[test]
fn a_resumed_expert_run_checks_its_checkpoint_against_the_run_directory() {
    let dir = tempfile::tempdir().unwrap();
    let run_dir = dir.path().join("run");
    let policy = dir.path().join("e.policy");
    let expert = |steps: &str, resume: bool| {
        let mut args = vec![
            "expert",
            "train",
            "--env",
            "half-cheetah",
            "--warmup",
            "300",
        ];
        args.extend(["--steps", steps, "--run-dir", path_str(&run_dir)]);
        args.extend(["-o", path_str(&policy)]);
        if resume {
            args.push("--resume");
        }
        run(&args)
    };
    let out = expert("300", false);
    assert_ok(&out);
    let checkpoint = run_dir.join("checkpoint.safetensors");
    let log = run_dir.join("log.jsonl");
    let good = fs::read(&checkpoint).unwrap();
    let log_before = fs::read(&log).unwrap();
    edit_checkpoint(
        &checkpoint,
        |s| s["run"]["log_bytes"] = 1_000_000_000_000u64.into(),
        |_, _| {},
    );
    assert_fails(
        &expert("400", true),
        1,
        &["log.jsonl", "does not match its checkpoint"],
    );
    assert_eq!(fs::read(&log).unwrap(), log_before, "the log was extended");
    fs::write(&checkpoint, &good).unwrap();
    edit_checkpoint(
        &checkpoint,
        |s| s["step"] = 1_000_000_000_000_000u64.into(),
        |_, _| {},
    );
    assert_fails(
        &expert("400", true),
        1,
        &["checkpoint.safetensors", "is beyond the run's"],
    );
    fs::write(&checkpoint, &good).unwrap();
    edit_checkpoint(
        &checkpoint,
        |_| {},
        |header, data| {
            let (name, tensor) = header
                .as_object()
                .unwrap()
                .iter()
                .find(|(name, _)| name.starts_with("actor.") && name.ends_with("weight"))
                .expect("an actor weight");
            let start = tensor["data_offsets"][0].as_u64().unwrap() as usize;
            data[start..start + 4].copy_from_slice(&f32::NAN.to_le_bytes());
            println!("poisoned {name}");
        },
    );
    assert_fails(
        &expert("400", true),
        1,
        &["checkpoint.safetensors", "is not finite"],
    );
}
