//! Figures and the summary table from a results file's points.

use super::*;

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
