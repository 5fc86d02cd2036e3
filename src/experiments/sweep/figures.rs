//! Figures and the summary table from a results file.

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
enum Panel {
    ActionErrorNoisy,
    ActionErrorNoiseless,
    ActionErrorNoisyClamped,
    ReturnTcn,
    ForwardTcn,
    ReturnNoiseless,
    SuccessTcn,
}

impl Panel {
    const ALL: [Panel; 7] = [
        Panel::ActionErrorNoisy,
        Panel::ActionErrorNoiseless,
        Panel::ActionErrorNoisyClamped,
        Panel::ReturnTcn,
        Panel::ForwardTcn,
        Panel::ReturnNoiseless,
        Panel::SuccessTcn,
    ];

    /// File name part.
    fn stem(self) -> &'static str {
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
    fn title(self) -> &'static str {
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

    fn y_label(self) -> &'static str {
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
    fn of_scores(self, s: &Scores) -> (f64, f64) {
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

    fn of_point(self, p: &Point) -> Estimate {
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
    fn shows_expert(self) -> bool {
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

/// A figure to draw: its file name stem (without extension) and the plot.
#[derive(Debug, Clone, PartialEq)]
pub struct Figure {
    /// File name without extension, e.g. `half-cheetah-sigma3-return-tcn`.
    pub stem: String,
    /// The plot.
    pub plot: LinePlot,
}

/// The learners in figure order.
fn learners() -> impl Iterator<Item = Learner> {
    Algo::value_variants().iter().map(|&a| Learner::Algo(a))
}

/// Distinct values, sorted.
fn distinct<T: PartialOrd + Copy>(values: impl Iterator<Item = T>) -> Vec<T> {
    let mut out: Vec<T> = Vec::new();
    for v in values {
        if !out.contains(&v) {
            out.push(v);
        }
    }
    out.sort_by(|a, b| a.partial_cmp(b).expect("finite values"));
    out
}

/// The paper's panels from summarised points: per env and sigma, each quantity against
/// data size (one line per learner, the expert's return as a reference line); and per
/// env and size holding several sigmas, each quantity against sigma (the expert as a line
/// under TCN, as a reference without noise).
pub fn figures(points: &[Point]) -> Vec<Figure> {
    let mut figures = Vec::new();
    let envs: Vec<EnvName> = points.iter().fold(Vec::new(), |mut envs, p| {
        if !envs.contains(&p.env) {
            envs.push(p.env);
        }
        envs
    });
    for env in envs {
        // The goal panel only where the env has a goal state.
        let has_goal = env.make(None).is_ok_and(|e| e.goal().is_some());
        let panels = || {
            Panel::ALL
                .into_iter()
                .filter(move |&p| p != Panel::SuccessTcn || has_goal)
        };
        let of_env: Vec<&Point> = points.iter().filter(|p| p.env == env).collect();
        let expert = |sigma: f64| {
            of_env
                .iter()
                .find(|p| p.learner == Learner::Expert && p.sigma == sigma)
        };
        let learned = || of_env.iter().filter(|p| p.size.is_some());
        for sigma in distinct(learned().map(|p| p.sigma)) {
            for panel in panels() {
                let series = learners()
                    .map(|learner| Series {
                        name: learner.label().into(),
                        points: distinct(
                            learned()
                                .filter(|p| p.learner == learner && p.sigma == sigma)
                                .filter_map(|p| p.size),
                        )
                        .into_iter()
                        .filter_map(|size| {
                            learned().find(|p| {
                                p.learner == learner && p.sigma == sigma && p.size == Some(size)
                            })
                        })
                        .map(|p| {
                            let e = panel.of_point(p);
                            (p.size.unwrap_or(0) as f64, e.mean, e.se)
                        })
                        .collect(),
                    })
                    .filter(|s| !s.points.is_empty())
                    .collect();
                let reference_lines = expert(sigma)
                    .filter(|_| panel.shows_expert())
                    .map(|e| {
                        let v = panel.of_point(e);
                        (format!("expert ({} episodes)", v.n), v.mean)
                    })
                    .into_iter()
                    .collect();
                figures.push(Figure {
                    stem: format!("{env}-sigma{}-{}", sigma_text(sigma), panel.stem()),
                    plot: LinePlot {
                        title: format!("{env}, σ = {}: {}", sigma_text(sigma), panel.title()),
                        x_label: "training trajectories".into(),
                        y_label: panel.y_label().into(),
                        series,
                        reference_lines,
                    },
                });
            }
        }
        for size in distinct(learned().filter_map(|p| p.size)) {
            let sigmas = distinct(learned().filter(|p| p.size == Some(size)).map(|p| p.sigma));
            if sigmas.len() < 2 {
                continue;
            }
            for panel in panels() {
                let line = |learner: Learner, size: Option<usize>| Series {
                    name: learner.label().into(),
                    points: sigmas
                        .iter()
                        .filter_map(|&sigma| {
                            of_env.iter().find(|p| {
                                p.learner == learner && p.sigma == sigma && p.size == size
                            })
                        })
                        .map(|p| {
                            let e = panel.of_point(p);
                            (p.sigma, e.mean, e.se)
                        })
                        .collect(),
                };
                let mut series: Vec<Series> = learners().map(|l| line(l, Some(size))).collect();
                let mut reference_lines = Vec::new();
                match panel {
                    Panel::ReturnTcn | Panel::ForwardTcn | Panel::SuccessTcn => {
                        series.push(line(Learner::Expert, None))
                    }
                    Panel::ReturnNoiseless => {
                        let values: Vec<f64> = sigmas
                            .iter()
                            .filter_map(|&s| expert(s))
                            .map(|e| panel.of_point(e).mean)
                            .collect();
                        if !values.is_empty() {
                            reference_lines.push(("expert".to_string(), mean_se(&values).0));
                        }
                    }
                    Panel::ActionErrorNoisy
                    | Panel::ActionErrorNoiseless
                    | Panel::ActionErrorNoisyClamped => {}
                }
                series.retain(|s| !s.points.is_empty());
                figures.push(Figure {
                    stem: format!("{env}-n{size}-vs-sigma-{}", panel.stem()),
                    plot: LinePlot {
                        title: format!("{env}, {size} trajectories: {} against σ", panel.title()),
                        x_label: "confounding noise scale σ".into(),
                        y_label: panel.y_label().into(),
                        series,
                        reference_lines,
                    },
                });
            }
        }
    }
    figures
}

/// Draws the [`figures`] of summarised points into `out_dir`, each as PNG and SVG;
/// returns the files written. An existing figure is replaced only with `force` (and only
/// a regular file), checked for every figure before the first is drawn.
pub fn plot(points: &[Point], out_dir: &Path, force: bool) -> Result<Vec<PathBuf>> {
    let figures = figures(points);
    if figures.is_empty() {
        return Err(Error::Invalid("no learner results to plot".into()));
    }
    crate::analysis::plot::render_figures(
        figures.iter().map(|f| (f.stem.as_str(), &f.plot)),
        out_dir,
        force,
    )
}

/// The summary table: per env and sigma, the expert and each learner at the largest size,
/// mean ± s.e. of the returns, forward reward under TCN and action errors.
pub fn table(points: &[Point]) -> String {
    let mut out = String::new();
    let pm = |e: Estimate| format!("{:.1} ± {:.1}", e.mean, e.se);
    let pm3 = |e: Estimate| format!("{:.3} ± {:.3}", e.mean, e.se);
    let mut seen: Vec<(EnvName, String)> = Vec::new();
    for p in points {
        let id = (p.env, sigma_text(p.sigma));
        if seen.contains(&id) {
            continue;
        }
        seen.push(id);
        let here = || {
            points
                .iter()
                .filter(move |q| q.env == p.env && q.sigma == p.sigma)
        };
        let Some(size) = here().filter_map(|q| q.size).max() else {
            continue;
        };
        out.push_str(&format!(
            "{}, sigma {}, {size} trajectories (learners: mean ± s.e. over seeds; expert: over episodes)\n",
            p.env,
            sigma_text(p.sigma)
        ));
        out.push_str(&format!(
            "{:<12} {:>5} {:>18} {:>18} {:>18} {:>18} {:>18} {:>18} {:>14}\n",
            "",
            "seeds",
            "return tcn",
            "forward tcn",
            "return noiseless",
            "error noisy",
            "clamped noisy",
            "error noiseless",
            "bias removed"
        ));
        let rows = here().filter(|q| q.learner == Learner::Expert).chain(
            learners().filter_map(|l| here().find(|q| q.learner == l && q.size == Some(size))),
        );
        for q in rows {
            out.push_str(&format!(
                "{:<12} {:>5} {:>18} {:>18} {:>18} {:>18} {:>18} {:>18} {:>14}\n",
                q.learner.label(),
                if q.size.is_some() {
                    q.action_error_noisy.n.to_string()
                } else {
                    "-".into()
                },
                pm(q.return_tcn),
                pm(q.forward_tcn),
                pm(q.return_noiseless),
                pm3(q.action_error_noisy),
                pm3(q.action_error_noisy_clamped),
                pm3(q.action_error_noiseless),
                q.bias_removed
                    .map_or("-".into(), |e| format!("{:.2} ± {:.2}", e.mean, e.se))
            ));
        }
    }
    out
}
