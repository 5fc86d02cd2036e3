//! What the demo reports: a row per policy, an act's table and timings, the whole run,
//! and their text for a terminal.

use std::path::PathBuf;

use serde::{Deserialize, Serialize};

use super::{Act, DemoConfig};
use crate::env::Reward;

/// One row of the comparison table.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DemoRow {
    /// "expert", "bc", "doubil", "residuil", "2sls" or "oracle".
    pub name: String,
    /// Mean return under the TCN noise.
    pub return_tcn: f64,
    /// Mean reward terms per episode under TCN.
    pub terms_tcn: Reward,
    /// Mean return without noise.
    pub return_noiseless: f64,
    /// Mean reward terms per episode without noise.
    pub terms_noiseless: Reward,
    /// Action error against the expert on the noisy test states.
    pub action_error_noisy: f64,
    /// Action error on the noiseless test states.
    pub action_error_noiseless: f64,
    /// Action error of the outputs clamped to the action box, on the noisy test states.
    pub action_error_noisy_clamped: f64,
    /// Share of BC's bias removed on the noisy test states, `(err_BC - err) / (err_BC -
    /// err_oracle)` (none for the expert).
    pub bias_removed: Option<f64>,
    /// Training wall time in seconds (0 for the expert).
    pub train_s: f64,
}

/// What one act found.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ActReport {
    /// What ran.
    pub act: Act,
    /// The act's folder of recordings and policies.
    pub dir: PathBuf,
    /// Wall time of recording in seconds.
    pub record_s: f64,
    /// Wall time of evaluation in seconds.
    pub eval_s: f64,
    /// Total wall time in seconds.
    pub total_s: f64,
    /// Expert first, then the learners.
    pub rows: Vec<DemoRow>,
    /// The files of episodes under the noise with the scene, one per row (none when the
    /// act writes none).
    pub watch: Vec<PathBuf>,
}

/// The demo's results.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DemoReport {
    /// What ran.
    pub config: DemoConfig,
    /// Each act's results.
    pub acts: Vec<ActReport>,
    /// Total wall time in seconds.
    pub total_s: f64,
}

impl std::fmt::Display for DemoReport {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        for (i, act) in self.acts.iter().enumerate() {
            if i > 0 {
                writeln!(f)?;
            }
            write!(f, "Act {}, {}. {act}", i + 1, act.act.title)?;
            writeln!(f)?;
        }
        write!(
            f,
            "total {:.1} s (results in {})",
            self.total_s,
            self.config.out_dir.display()
        )
    }
}

impl std::fmt::Display for ActReport {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let c = &self.act;
        writeln!(
            f,
            "{}: {} demonstrations under TCN (sigma {}, H {}), {} steps per fit, {} evaluation episodes per cell",
            c.env, c.episodes, c.noise.sigma, c.noise.horizon, c.steps, c.eval_episodes
        )?;
        writeln!(
            f,
            "{:<9} {:>11} {:>11} {:>12} {:>10} {:>10} {:>10} {:>10} {:>9} {:>8}",
            "",
            "return tcn",
            "forward tcn",
            "return clean",
            "fwd clean",
            "err noisy",
            "clamped",
            "err clean",
            "bias gone",
            "train s"
        )?;
        for r in &self.rows {
            writeln!(
                f,
                "{:<9} {:>11.1} {:>11.1} {:>12.1} {:>10.1} {:>10.4} {:>10.4} {:>10.4} {:>9} {:>8.1}",
                r.name,
                r.return_tcn,
                r.terms_tcn.forward,
                r.return_noiseless,
                r.terms_noiseless.forward,
                r.action_error_noisy,
                r.action_error_noisy_clamped,
                r.action_error_noiseless,
                r.bias_removed.map_or("-".into(), |b| format!("{:.2}", b)),
                r.train_s
            )?;
        }
        if let Some(first) = self.watch.first() {
            writeln!(
                f,
                "episodes under the noise to watch in Foxglove: {} (and one per learner beside it)",
                first.display()
            )?;
        }
        write!(
            f,
            "recording {:.1} s, evaluation {:.1} s, act {:.1} s",
            self.record_s, self.eval_s, self.total_s
        )
    }
}
