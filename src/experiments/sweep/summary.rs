//! A results file's rows averaged into points: each learner over its dataset seeds, the
//! expert as evaluated, and the quantities the figures show.

use super::*;

/// A mean with its standard error.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Estimate {
    /// The mean.
    pub mean: f64,
    /// Its standard error (0 when it rests on one value).
    pub se: f64,
    /// How many values it averages: dataset seeds for a learner, evaluation episodes for
    /// the expert's returns.
    pub n: usize,
}

/// A learner at one (env, sigma, size), over its dataset seeds; or the expert at one
/// (env, sigma), over its evaluation episodes.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Point {
    /// The environment.
    pub env: EnvName,
    /// The noise scale.
    pub sigma: f64,
    /// Training episodes (`None` for the expert).
    pub size: Option<usize>,
    /// Whose scores.
    pub learner: Learner,
    /// Action error on the noisy test states.
    pub action_error_noisy: Estimate,
    /// Action error on the noiseless test states.
    pub action_error_noiseless: Estimate,
    /// Action error of the clamped outputs on the noisy test states.
    pub action_error_noisy_clamped: Estimate,
    /// Share of BC's bias removed on the noisy test states, `(err_BC - err) / (err_BC -
    /// err_oracle)`, paired by dataset seed (where BC and the oracle ran on the same data).
    pub bias_removed: Option<Estimate>,
    /// Return under TCN.
    pub return_tcn: Estimate,
    /// Forward reward under TCN.
    pub forward_tcn: Estimate,
    /// Return without noise.
    pub return_noiseless: Estimate,
    /// Share of episodes under TCN that reached the env's goal (the lander's landing rate).
    pub success_tcn: Estimate,
}

/// The quantities the figures show, one panel each.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(super) enum Panel {
    ActionErrorNoisy,
    ActionErrorNoiseless,
    ActionErrorNoisyClamped,
    ReturnTcn,
    ForwardTcn,
    ReturnNoiseless,
    SuccessTcn,
}

impl Panel {
    pub(super) const ALL: [Panel; 7] = [
        Panel::ActionErrorNoisy,
        Panel::ActionErrorNoiseless,
        Panel::ActionErrorNoisyClamped,
        Panel::ReturnTcn,
        Panel::ForwardTcn,
        Panel::ReturnNoiseless,
        Panel::SuccessTcn,
    ];

    /// File name part.
    pub(super) fn stem(self) -> &'static str {
        match self {
            Panel::ActionErrorNoisy => "action-error-noisy",
            Panel::ActionErrorNoiseless => "action-error-noiseless",
            Panel::ActionErrorNoisyClamped => "action-error-noisy-clamped",
            Panel::ReturnTcn => "return-tcn",
            Panel::ForwardTcn => "forward-tcn",
            Panel::ReturnNoiseless => "return-noiseless",
            Panel::SuccessTcn => "success-tcn",
        }
    }

    /// What the panel shows, for its title.
    pub(super) fn title(self) -> &'static str {
        match self {
            Panel::ActionErrorNoisy => "action error on noisy test states",
            Panel::ActionErrorNoiseless => "action error on noiseless test states",
            Panel::ActionErrorNoisyClamped => "action error of clamped outputs, noisy test states",
            Panel::ReturnTcn => "return under TCN",
            Panel::ForwardTcn => "forward reward under TCN",
            Panel::ReturnNoiseless => "return without noise",
            Panel::SuccessTcn => "goal reached under TCN (lander: landed)",
        }
    }

    pub(super) fn y_label(self) -> &'static str {
        match self {
            Panel::ActionErrorNoisy | Panel::ActionErrorNoiseless => {
                "action error |π(s) − π_E(s)|² (mean ± s.e.)"
            }
            Panel::ActionErrorNoisyClamped => "action error |clamp(π(s)) − π_E(s)|² (mean ± s.e.)",
            Panel::ReturnTcn | Panel::ReturnNoiseless => "return per episode (mean ± s.e.)",
            Panel::ForwardTcn => "forward reward per episode (mean ± s.e.)",
            Panel::SuccessTcn => "share of episodes (mean ± s.e.)",
        }
    }

    /// The panel's value in one row's scores, and its standard error within the row
    /// (over evaluation episodes; 0 for the action errors).
    pub(super) fn of_scores(self, s: &Scores) -> (f64, f64) {
        match self {
            Panel::ActionErrorNoisy => (s.action_error_noisy, 0.0),
            Panel::ActionErrorNoiseless => (s.action_error_noiseless, 0.0),
            Panel::ActionErrorNoisyClamped => (s.action_error_noisy_clamped, 0.0),
            Panel::ReturnTcn => (s.tcn.mean, s.tcn.se),
            Panel::ForwardTcn => (s.tcn.terms.forward, s.tcn.terms_se.forward),
            Panel::ReturnNoiseless => (s.noiseless.mean, s.noiseless.se),
            Panel::SuccessTcn => (s.tcn.success, 0.0),
        }
    }

    pub(super) fn of_point(self, p: &Point) -> Estimate {
        match self {
            Panel::ActionErrorNoisy => p.action_error_noisy,
            Panel::ActionErrorNoiseless => p.action_error_noiseless,
            Panel::ActionErrorNoisyClamped => p.action_error_noisy_clamped,
            Panel::ReturnTcn => p.return_tcn,
            Panel::ForwardTcn => p.forward_tcn,
            Panel::ReturnNoiseless => p.return_noiseless,
            Panel::SuccessTcn => p.success_tcn,
        }
    }

    /// Whether the expert belongs on the panel (its action error is zero by definition).
    pub(super) fn shows_expert(self) -> bool {
        !matches!(
            self,
            Panel::ActionErrorNoisy | Panel::ActionErrorNoiseless | Panel::ActionErrorNoisyClamped
        )
    }
}

/// Averages a results file's rows into points: each learner over its dataset seeds, the
/// expert as evaluated. The learner rows must share one training-settings hash, or
/// `train_hash` must pick one (the error lists those present).
pub fn summarize(rows: &[Row], train_hash: Option<&str>) -> Result<Vec<Point>> {
    let mut hashes: Vec<(&str, usize)> = Vec::new();
    for hash in rows.iter().filter_map(|r| r.key.train_hash.as_deref()) {
        match hashes.iter_mut().find(|(h, _)| *h == hash) {
            Some((_, n)) => *n += 1,
            None => hashes.push((hash, 1)),
        }
    }
    let chosen = match train_hash {
        Some(h) if hashes.iter().any(|(x, _)| *x == h) => Some(h),
        Some(h) => {
            return Err(Error::Invalid(format!(
                "no learner rows with training settings {h}; the results hold {}",
                describe_hashes(&hashes)
            )))
        }
        None if hashes.len() > 1 => {
            return Err(Error::Invalid(format!(
                "the results mix learner rows of several training settings ({}): pick one \
                 with --config HASH",
                describe_hashes(&hashes)
            )))
        }
        None => hashes.first().map(|(h, _)| *h),
    };
    let index = Index::new(
        rows.iter()
            .filter(|r| r.key.train_hash.is_none() || r.key.train_hash.as_deref() == chosen)
            .map(|r| Located {
                row: r.clone(),
                path: PathBuf::new(),
                line: 0,
            })
            .collect(),
    )?;
    // Group by (env, sigma, size, learner), in order of first appearance.
    let mut groups: Vec<(CellKey, Vec<&Row>)> = Vec::new();
    for row in index.rows.iter().map(|l| &l.row) {
        let same = |k: &CellKey| {
            k.env == row.key.env
                && sigma_text(k.sigma) == sigma_text(row.key.sigma)
                && k.size == row.key.size
                && k.learner == row.key.learner
        };
        match groups.iter_mut().find(|(k, _)| same(k)) {
            Some((_, rows)) => rows.push(row),
            None => groups.push((row.key.clone(), vec![row])),
        }
    }
    // The noisy-state action error of `learner` on the same data as `row`.
    let error_of = |row: &Row, learner: Learner| {
        index.rows.iter().map(|l| &l.row).find_map(|r| {
            let k = &r.key;
            (k.learner == learner
                && k.env == row.key.env
                && sigma_text(k.sigma) == sigma_text(row.key.sigma)
                && k.size == row.key.size
                && k.seed == row.key.seed)
                .then_some(r.scores.action_error_noisy)
        })
    };
    Ok(groups
        .into_iter()
        .map(|(key, rows)| {
            let shares: Option<Vec<f64>> = (key.learner != Learner::Expert)
                .then(|| {
                    rows.iter()
                        .map(|r| {
                            let bc = error_of(r, Learner::Algo(Algo::Bc))?;
                            let oracle = error_of(r, Learner::Algo(Algo::Oracle))?;
                            Some(bias_removed(bc, r.scores.action_error_noisy, oracle))
                        })
                        .collect()
                })
                .flatten();
            let bias_removed = shares.map(|s| {
                let (mean, se) = mean_se(&s);
                Estimate {
                    mean,
                    se,
                    n: s.len(),
                }
            });
            let estimate = |panel: Panel| {
                if let [row] = rows[..] {
                    if key.learner == Learner::Expert {
                        let (mean, se) = panel.of_scores(&row.scores);
                        let n = match panel {
                            Panel::ReturnNoiseless => row.scores.noiseless.episodes,
                            Panel::ReturnTcn | Panel::ForwardTcn | Panel::SuccessTcn => {
                                row.scores.tcn.episodes
                            }
                            _ => 1,
                        };
                        return Estimate { mean, se, n };
                    }
                }
                let values: Vec<f64> = rows.iter().map(|r| panel.of_scores(&r.scores).0).collect();
                let (mean, se) = mean_se(&values);
                Estimate {
                    mean,
                    se,
                    n: values.len(),
                }
            };
            Point {
                env: key.env,
                sigma: key.sigma,
                size: key.size,
                learner: key.learner,
                action_error_noisy: estimate(Panel::ActionErrorNoisy),
                action_error_noiseless: estimate(Panel::ActionErrorNoiseless),
                action_error_noisy_clamped: estimate(Panel::ActionErrorNoisyClamped),
                bias_removed,
                return_tcn: estimate(Panel::ReturnTcn),
                forward_tcn: estimate(Panel::ForwardTcn),
                return_noiseless: estimate(Panel::ReturnNoiseless),
                success_tcn: estimate(Panel::SuccessTcn),
            }
        })
        .collect())
}

fn describe_hashes(hashes: &[(&str, usize)]) -> String {
    hashes
        .iter()
        .map(|(h, n)| format!("{h}: {n} rows"))
        .collect::<Vec<_>>()
        .join(", ")
}
