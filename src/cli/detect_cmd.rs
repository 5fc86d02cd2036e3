//! `causil detect`: is there temporally correlated noise in this data, and where?

use std::path::PathBuf;

use clap::Args;

use super::interrupt_flag;
use super::output::{outln, print_json, progress};
use super::LearnerArgs;
use crate::analysis::detect::{detect, DetectConfig};
use crate::data::Recording;
use crate::learn::{Algo, FitContext};

/// Tests a recording for temporally correlated noise: fits BC and an IV learner on two
/// halves of the episodes, cross-fits their gap on held-out states (an estimate of
/// E|E[u|s]|^2, the noise BC learned) over several random splits, and reports "TCN
/// detected" only when the gap is significant (one-sided t-test over the splits) and the
/// halves agree on its direction. Names the regions of observation space where the gap
/// is largest.
#[derive(Args)]
pub struct DetectArgs {
    /// The recording.
    #[arg(long)]
    data: PathBuf,
    /// The IV learner compared with BC.
    #[arg(long, value_enum, default_value = "residuil")]
    iv: Algo,
    /// Random splits of the episodes into halves (2 to 1000).
    #[arg(long, default_value_t = 4, value_parser = super::count(2, 1000))]
    splits: usize,
    /// Fraction of the episodes held out as the states the gap is measured on, in (0, 1).
    #[arg(long, default_value_t = 0.2, value_parser = super::fraction, allow_hyphen_values = true)]
    held_out: f64,
    /// Significance level, in (0, 1).
    #[arg(long, default_value_t = 0.05, value_parser = super::probability, allow_hyphen_values = true)]
    alpha: f64,
    /// Least cosine similarity between the halves' gap fields for a detection, in [-1, 1].
    #[arg(long, default_value_t = 0.25, value_parser = super::cosine, allow_hyphen_values = true)]
    min_agreement: f64,
    /// Instrument lag H (default: the recording's noise horizon).
    #[arg(long = "lag", alias = "horizon")]
    lag: Option<usize>,
    #[command(flatten)]
    learner: LearnerArgs,
    /// Print JSON instead of text.
    #[arg(long)]
    json: bool,
}

pub fn run(args: DetectArgs) -> anyhow::Result<()> {
    crate::nn::nets::init_torch(1)?;
    let recording = Recording::open(&args.data)?;
    let config = DetectConfig {
        iv: args.iv,
        splits: args.splits,
        held_out: args.held_out,
        alpha: args.alpha,
        min_agreement: args.min_agreement,
        train: args.learner.config(Algo::Bc, args.lag, None),
    };
    let bar = progress(0, "detect");
    let mut ctx = FitContext {
        log: None,
        progress: &|stage, step, total, _| {
            bar.set_prefix(stage.to_string());
            bar.set_length(total as u64);
            bar.set_position(step as u64);
        },
        interrupted: interrupt_flag(),
    };
    let report = detect(&recording, &config, &mut ctx)?;
    bar.finish_and_clear();
    if args.json {
        return print_json(&report);
    }
    outln!(
        "{}: gap E|E[u|s]|^2 = {:.5} ± {:.5} (s.e. over {} splits), p = {:.4}, agreement {:.2}",
        if report.detected {
            "TCN detected"
        } else {
            "no TCN detected"
        },
        report.gap,
        report.standard_error,
        report.per_split.len(),
        report.p_value,
        report.agreement
    );
    let names = &recording.info.obs_names;
    for r in &report.regions {
        outln!(
            "  largest where obs[{}] ({}) in [{:.3}, {:.3}]: {:.2}x the mean gap",
            r.dim,
            names.get(r.dim).map_or("?", String::as_str),
            r.low,
            r.high,
            r.relative_gap
        );
    }
    Ok(())
}
