//! A recording is readable without causil: the Python `mcap` package reads it.

use std::path::Path;
use std::process::Command;

use causil::env::noise::{NoiseConfig, NoiseDims};

use crate::common;

#[test]
fn python_mcap_reads_a_recording() {
    let python = Command::new("python3").args(["-c", "import mcap"]).output();
    assert!(
        matches!(&python, Ok(out) if out.status.success()),
        "the Python mcap package is not available ({python:?}): run `pip install mcap`"
    );

    let dir = tempfile::tempdir().unwrap();
    let noise = NoiseConfig::new(0.3, 1, NoiseDims::Shared);
    let recording = common::lqg_recording(dir.path(), 3, noise, 4);
    let path = recording.path.clone();

    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/interop/read_mcap.py");
    let out = Command::new("python3")
        .arg(&script)
        .arg(&path)
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "read_mcap.py failed: {stderr}");
    let summary: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let steps = recording.steps();
    assert_eq!(summary["env"], "lqg");
    assert_eq!(summary["format_version"], 1);
    assert_eq!(
        (summary["obs_dim"].clone(), summary["act_dim"].clone()),
        (2.into(), 1.into())
    );
    assert_eq!(summary["episodes"], 3);
    assert_eq!(summary["steps"], steps);
    assert_eq!(summary["messages"]["/step"], steps);
    assert_eq!(summary["messages"]["/state"], steps);
    assert_eq!(summary["messages"]["/episode"], 3);
    // Python's JSON reads the same returns, to the bit.
    let returns: Vec<f64> = recording.episodes.iter().map(|e| e.summary.ret()).collect();
    let python_returns: Vec<f64> = serde_json::from_value(summary["returns"].clone()).unwrap();
    let bits = |v: &[f64]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
    assert_eq!(bits(&python_returns), bits(&returns));
}

/// The Python package in `python/` (recordings as numpy arrays, policies as callables)
/// passes its own tests against this build's binary: its readers agree with causil's
/// files and its policy reproduces `causil eval`'s action error to 1e-5 relative.
#[test]
fn the_python_package_reads_causils_files() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let out = Command::new("python3")
        .args(["-m", "unittest", "discover", "-s", "python/tests", "-v"])
        .current_dir(root)
        .env("PYTHONPATH", root.join("python"))
        .env("CAUSIL_BIN", env!("CARGO_BIN_EXE_causil"))
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(
        out.status.success(),
        "the Python package's tests failed:\n{stderr}"
    );
    assert!(stderr.contains("OK"), "{stderr}");
    assert!(!stderr.contains("skipped"), "tests were skipped:\n{stderr}");
}
