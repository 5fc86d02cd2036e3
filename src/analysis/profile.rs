//! How an expert holds up under the noise: its return, forward distance and episode
//! length under TCN at several noise scales (`causil expert profile`), for the README's
//! table and figures of the shipped experts.

use serde::{Deserialize, Serialize};

use crate::analysis::plot::{LinePlot, Series};
use crate::data::eval::{evaluate, mean_se, EvalConfig};
use crate::env::noise::NoiseConfig;
use crate::env::Env;
use crate::error::Result;
use crate::policy::Policy;

/// One expert under one noise scale, over `episodes` episodes.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ProfileRow {
    /// The expert (its file, as given).
    pub expert: String,
    /// Hash of the expert's file.
    pub hash: String,
    /// The noise scale (0: noiseless).
    pub sigma: f64,
    /// Episodes run.
    pub episodes: usize,
    /// Mean return and its standard error.
    pub return_mean: f64,
    /// Standard error of the mean return.
    pub return_se: f64,
    /// Mean forward reward per episode (the distance covered over dt, summed), and its
    /// standard error.
    pub forward_mean: f64,
    /// Standard error of the mean forward reward.
    pub forward_se: f64,
    /// Mean episode length in steps.
    pub length_mean: f64,
    /// Standard error of the mean length.
    pub length_se: f64,
}

/// Runs `policy` on `env` for `episodes` episodes at each of `sigmas` (TCN with `noise`'s
/// horizon and dims), seeded by `seed` (the same episodes at every scale).
pub fn profile(
    env: &dyn Env,
    policy: &dyn Policy,
    (expert, hash): (&str, &str),
    noise: NoiseConfig,
    sigmas: &[f64],
    episodes: usize,
    seed: u64,
) -> Result<Vec<ProfileRow>> {
    sigmas
        .iter()
        .map(|&sigma| {
            let noise = NoiseConfig { sigma, ..noise };
            noise.validate()?;
            let config = EvalConfig {
                episodes,
                noise,
                seed,
            };
            let runs = evaluate(env, policy, &config)?;
            let of = |f: &dyn Fn(&crate::data::rollout::EpisodeSummary) -> f64| {
                mean_se(&runs.iter().map(f).collect::<Vec<f64>>())
            };
            let (return_mean, return_se) = of(&|e| e.ret());
            let (forward_mean, forward_se) = of(&|e| e.reward.forward);
            let (length_mean, length_se) = of(&|e| e.steps as f64);
            Ok(ProfileRow {
                expert: expert.to_string(),
                hash: hash.to_string(),
                sigma,
                episodes,
                return_mean,
                return_se,
                forward_mean,
                forward_se,
                length_mean,
                length_se,
            })
        })
        .collect()
}

/// The three figures of a profile (return, forward, episode length against sigma), one
/// line per expert, with their file-name stems.
pub fn figures(env: &str, rows: &[ProfileRow]) -> Vec<(&'static str, LinePlot)> {
    let mut experts: Vec<&str> = rows.iter().map(|r| r.expert.as_str()).collect();
    experts.dedup();
    let panel = |stem: &'static str, y_label: &str, value: &dyn Fn(&ProfileRow) -> (f64, f64)| {
        let series = experts
            .iter()
            .map(|&name| Series {
                name: name.to_string(),
                points: rows
                    .iter()
                    .filter(|r| r.expert == name)
                    .map(|r| {
                        let (y, se) = value(r);
                        (r.sigma, y, se)
                    })
                    .collect(),
            })
            .collect();
        let plot = LinePlot {
            title: format!("{env} experts under TCN: {y_label}"),
            x_label: "noise sigma".into(),
            y_label: y_label.into(),
            series,
            reference_lines: vec![],
        };
        (stem, plot)
    };
    vec![
        panel("return", "return per episode", &|r| {
            (r.return_mean, r.return_se)
        }),
        panel("forward", "forward reward per episode", &|r| {
            (r.forward_mean, r.forward_se)
        }),
        panel("length", "episode length (steps)", &|r| {
            (r.length_mean, r.length_se)
        }),
    ]
}
