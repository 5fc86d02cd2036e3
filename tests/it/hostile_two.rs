//! The command line against a hostile user, round two (issue 25): sizes that cannot fit,
//! signals in every phase, outputs that are also inputs, full disks under a sweep, flags
//! that would silently change a result, stored paths that are not what they claim.

use std::fs;
use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use crate::hostile::{assert_fails, causil, kill, path_str, wait_until};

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
