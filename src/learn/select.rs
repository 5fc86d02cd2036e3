//! Which weights a fit returns, and the running weight average that two of the ways need.

use serde::{Deserialize, Serialize};

/// Which weights a fit returns.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "kebab-case")]
pub enum Select {
    /// The weights with the best held-out objective (early stopping after `patience`
    /// validations without improvement). Right where the objective is precise (BC's
    /// held-out error); wrong where its noise is as large as the differences it has to
    /// rank (an IV learner's projected error), since it then returns a random early step.
    Best,
    /// The whole step budget, then the average of the weights over its second half
    /// (tail or Polyak averaging): no noisy selection, and the averaging cancels the
    /// gradient noise that drives an ill-posed objective along its flat directions.
    Average,
    /// A ladder of budgets, 1, 2, 4, ... passes over the rows up to the step budget, each
    /// ending in the average over its second half; keeps the smallest budget whose held-out
    /// objective is within one standard error of the best (see [`path`]). The amount of
    /// regularisation is chosen from the data and fades as they grow.
    Path,
}

/// Steps between two weight snapshots of [`Select::Average`].
pub(crate) const AVERAGE_EVERY: usize = 10;

/// A running mean of weights, layer by layer (f64 sums of f32 weights).
pub(crate) struct WeightAverage {
    sums: Vec<(Vec<f64>, Vec<f64>)>,
    /// Snapshots added.
    pub count: usize,
}

impl WeightAverage {
    /// An empty average.
    pub fn new() -> WeightAverage {
        WeightAverage {
            sums: Vec::new(),
            count: 0,
        }
    }

    /// Adds a snapshot of the weights.
    pub fn add(&mut self, layers: &[crate::nn::nets::Layer]) {
        if self.sums.is_empty() {
            self.sums = layers
                .iter()
                .map(|l| (vec![0.0; l.weight.len()], vec![0.0; l.bias.len()]))
                .collect();
        }
        for ((w, b), layer) in self.sums.iter_mut().zip(layers) {
            w.iter_mut()
                .zip(&layer.weight)
                .for_each(|(s, &v)| *s += v as f64);
            b.iter_mut()
                .zip(&layer.bias)
                .for_each(|(s, &v)| *s += v as f64);
        }
        self.count += 1;
    }

    /// The mean, shaped like `like`; `None` before the first snapshot.
    pub fn mean(&self, like: &[crate::nn::nets::Layer]) -> Option<Vec<crate::nn::nets::Layer>> {
        (self.count > 0).then(|| {
            let n = self.count as f64;
            like.iter()
                .zip(&self.sums)
                .map(|(l, (w, b))| crate::nn::nets::Layer {
                    weight: w.iter().map(|s| (s / n) as f32).collect(),
                    bias: b.iter().map(|s| (s / n) as f32).collect(),
                    ..l.clone()
                })
                .collect()
        })
    }
}
