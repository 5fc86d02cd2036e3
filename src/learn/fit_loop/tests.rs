use super::*;
use crate::nn::nets::NetConfig;
use crate::nn::scaling::Normalizer;

/// A learner whose every step reports the same loss and changes nothing.
struct Constant {
    pi: Mlp,
    val: Rows,
    loss: f64,
    /// How long each held-out objective takes.
    objective_time: std::time::Duration,
}

impl Learner for Constant {
    fn step(&mut self, _idx: &Tensor) -> Result<f64> {
        Ok(self.loss)
    }
    fn objective_rows(&self) -> Tensor {
        std::thread::sleep(self.objective_time);
        Tensor::ones(&[self.val.len() as i64], (Kind::Float, tch::Device::Cpu))
    }
    fn parts(&mut self) -> (&mut Mlp, &Rows) {
        (&mut self.pi, &self.val)
    }
}

fn constant(loss: f64) -> (tch::nn::VarStore, Constant) {
    let vs = tch::nn::VarStore::new(tch::Device::Cpu);
    let pi = Mlp::new(&vs.root(), 1, 1, &NetConfig::default()).unwrap();
    let normalizer = Normalizer {
        mean: vec![0.0],
        std: vec![1.0],
    };
    let val = Rows::new(&[0.0; 4], &[0.0; 4], &[0.0; 4], 4, &normalizer, &normalizer);
    let objective_time = std::time::Duration::ZERO;
    (
        vs,
        Constant {
            pi,
            val,
            loss,
            objective_time,
        },
    )
}

/// The default settings with this budget, minibatch and validation interval.
fn budget(steps: usize, batch: usize, val_every: usize) -> FitConfig {
    FitConfig {
        steps,
        batch,
        val_every,
        ..FitConfig::default()
    }
}

/// Fits `learner` on 100 rows with a training log: the report and the log's rows.
fn logged_fit(
    learner: &mut Constant,
    config: &FitConfig,
    select: Select,
) -> (FitReport, Vec<serde_json::Value>) {
    let mut log = Vec::new();
    let mut ctx = FitContext {
        log: Some(&mut log),
        ..FitContext::quiet()
    };
    let report = fit(learner, 100, config, select, "test", &mut ctx).unwrap();
    let rows = String::from_utf8(log)
        .unwrap()
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    (report, rows)
}

#[test]
fn progress_names_the_stages_own_budget_from_step_0_to_where_its_ladder_stopped() {
    let (_vs, mut learner) = constant(1.0);
    // 100 rows in batches of 10: budgets of 10, 20, 40, ... steps; a flat objective
    // keeps the first and settles after the fifth (160 steps), long before the first
    // validation of the interval (1000).
    let config = budget(5000, 10, 1000);
    let calls = std::sync::Mutex::new(Vec::new());
    let progress = |stage: &str, step: usize, total: usize, _: &Validation| {
        calls.lock().unwrap().push((stage.to_string(), step, total));
    };
    let report = {
        let never = AtomicBool::new(false);
        let mut ctx = FitContext {
            log: None,
            progress: &progress,
            interrupted: &never,
        };
        fit(&mut learner, 100, &config, Select::Path, "stage", &mut ctx).unwrap()
    };
    let calls = calls.into_inner().unwrap();
    assert_eq!(calls[0], ("stage".to_string(), 0, 5000));
    assert!(calls.iter().all(|(s, _, t)| s == "stage" && *t == 5000));
    assert_eq!(calls.last().unwrap().1, report.steps, "{calls:?}");
    assert!(report.steps < 1000, "{}", report.steps);
}

#[test]
fn once_the_ladder_scored_a_budget_the_periodic_checks_skip_the_objective() {
    let (_vs, mut learner) = constant(1.0);
    // 100 rows in batches of 10: the first budget ends at step 10; checks every 5.
    let (report, rows) = logged_fit(&mut learner, &budget(5000, 10, 5), Select::Path);
    assert!(report.path.is_some());
    let periodic = |r: &&serde_json::Value| r.get("candidate_epochs").is_none();
    let (before, after): (Vec<_>, Vec<_>) = rows
        .iter()
        .filter(periodic)
        .partition(|r| r["step"].as_u64().unwrap() < 10);
    assert!(!before.is_empty() && before.iter().all(|r| r["val_objective"].is_number()));
    assert!(after.len() > 5, "{rows:?}");
    assert!(after
        .iter()
        .all(|r| r.get("val_objective").is_none() && r["val_bc_mse"].is_number()));
    assert!(rows
        .iter()
        .filter(|r| !periodic(r))
        .all(|r| r["val_objective"].is_number()));
}

#[test]
fn the_time_per_step_leaves_out_the_validations() {
    let (_vs, mut learner) = constant(1.0);
    learner.objective_time = std::time::Duration::from_millis(20);
    // Validations at steps 0, 5, 10, 15 and 20 (and the kept weights' once more): at
    // least 100 ms of the fit's wall time, none of it in a step.
    let config = budget(20, 10, 5);
    let report = fit(
        &mut learner,
        100,
        &config,
        Select::Best,
        "test",
        &mut FitContext::quiet(),
    )
    .unwrap();
    assert!(report.wall_s >= 0.1, "{}", report.wall_s);
    let step_s = report.ms_per_step * report.steps as f64 / 1e3;
    assert!(
        step_s < report.wall_s / 2.0,
        "{step_s} s of {} s",
        report.wall_s
    );
}

#[test]
fn the_logged_training_loss_is_the_mean_over_each_interval_the_last_shorter_one_too() {
    let (_vs, mut learner) = constant(2.0);
    let (_, rows) = logged_fit(&mut learner, &budget(25, 4, 10), Select::Best);
    let losses: Vec<f64> = rows
        .iter()
        .map(|r| r["train_loss"].as_f64().unwrap())
        .collect();
    // Validations at steps 10, 20 and 25: the last interval has 5 steps.
    assert_eq!(losses, vec![2.0, 2.0, 2.0]);
}
