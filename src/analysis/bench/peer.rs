//! The peers the benchmarks run side by side: a reference implementation in Python, run
//! as a child process in the same command, reporting one JSON object on stdout.

use std::ffi::OsStr;

use super::*;

/// How to run a peer: the Python interpreter, and the script.
pub struct Peer {
    /// The interpreter: Debian's `/usr/bin/python3` (whose python3-torch is causil's
    /// libtorch) for the paper's loops, the environment `scripts/setup.sh` makes for
    /// Stable-Baselines3 (`.venv-peer/bin/python`, on the same torch).
    pub python: PathBuf,
    /// The script; `None`: the benchmark's own script from `bench/`, compiled in (as the
    /// shipped experts are), so that it runs from any directory.
    pub script: Option<PathBuf>,
}

impl Peer {
    /// Checks that the interpreter and a given script are files, before any work.
    pub(super) fn check(&self) -> Result<()> {
        for path in std::iter::once(&self.python).chain(&self.script) {
            if !path.is_file() {
                return Err(crate::Error::file(
                    path,
                    "the peer's interpreter or script is not a file here (see `scripts/setup.sh`)",
                ));
            }
        }
        Ok(())
    }

    /// Runs the script (the given one, or `builtin`'s `(file name, text)` written into
    /// `dir`) with `args` and parses its JSON report.
    pub(super) fn run<T: serde::de::DeserializeOwned>(
        &self,
        builtin: (&str, &str),
        dir: &Path,
        args: &[&OsStr],
    ) -> Result<T> {
        let script = match &self.script {
            Some(script) => script.clone(),
            None => {
                let path = dir.join(builtin.0);
                std::fs::write(&path, builtin.1).map_err(|e| crate::Error::io(&path, e))?;
                path
            }
        };
        let out = std::process::Command::new(&self.python)
            .arg(&script)
            .args(args)
            .output()
            .map_err(|e| crate::Error::io(&self.python, e))?;
        if !out.status.success() {
            return Err(crate::Error::Invalid(format!(
                "the peer {} failed: {}",
                script.display(),
                String::from_utf8_lossy(&out.stderr).trim()
            )));
        }
        serde_json::from_slice(&out.stdout).map_err(|e| {
            crate::Error::Invalid(format!("the peer's output is not its JSON report: {e}"))
        })
    }
}
