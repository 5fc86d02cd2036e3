use super::*;
use crate::learn::FitConfig;
use crate::nn::nets::{Layer, NetConfig};
use tch::{nn, Device};

/// A state model whose mixture does not depend on `z`: two components in one
/// dimension, weights 1/4 and 3/4, means -2 and 1, standard deviations 0.5 and 1.
fn fixed_mixture<'a>(vs: &nn::VarStore, rows: &'a Rows) -> StateModel<'a> {
    let config = NetConfig {
        hidden: Vec::new(),
        ..NetConfig::default()
    };
    let mut g = Mlp::new(&vs.root(), 1, 6, &config).unwrap();
    let logits = [0.25f32.ln(), 0.75f32.ln()];
    g.import(&[Layer {
        in_dim: 1,
        out_dim: 6,
        weight: vec![0.0; 6],
        bias: vec![logits[0], logits[1], -2.0, 1.0, 0.5f32.ln(), 0.0],
    }])
    .unwrap();
    StateModel {
        opt: FitConfig::default().optimizer(vs).unwrap(),
        g,
        components: 2,
        state_dim: 1,
        train: rows,
        val: rows,
    }
}

fn rows() -> Rows {
    let z = [0.0, 0.3, -1.0];
    let s = [0.7, -2.1, 3.0];
    Rows {
        z: Tensor::of_slice(&z.map(|v: f64| v as f32)).view([3, 1]),
        obs: Tensor::of_slice(&s.map(|v: f64| v as f32)).view([3, 1]),
        act: Tensor::zeros(&[3, 1], (Kind::Float, Device::Cpu)),
        expert: None,
    }
}

#[test]
fn the_nll_is_the_mixtures_and_its_draws_have_its_moments() {
    let vs = nn::VarStore::new(Device::Cpu);
    let rows = rows();
    let mut model = fixed_mixture(&vs, &rows);
    let density = |s: f64| {
        let n = |mu: f64, sd: f64| {
            (-(s - mu).powi(2) / (2.0 * sd * sd)).exp() / (sd * (2.0 * std::f64::consts::PI).sqrt())
        };
        0.25 * n(-2.0, 0.5) + 0.75 * n(1.0, 1.0)
    };
    let nll = Vec::<f32>::from(&model.nll_rows(&rows.z, &rows.obs));
    for (got, s) in nll.iter().zip([0.7, -2.1, 3.0]) {
        assert!((*got as f64 + density(s).ln()).abs() < 1e-5, "{got} at {s}");
    }
    // The mixture mean 0.25 (-2) + 0.75 (1) = 0.25 against the states.
    let (mean_err, expert) = model.held_out_error();
    let want = [0.7f64, -2.1, 3.0]
        .iter()
        .map(|s| (s - 0.25).powi(2))
        .sum::<f64>()
        / 3.0;
    assert!((mean_err - want).abs() < 1e-5 && expert.is_none());
    // 20000 draws per row: mean 0.25 and variance E[sd^2] + Var(mu) = 0.8125 + 1.6875
    // = 2.5, within about five standard errors (0.011 and 0.04).
    let draws = Vec::<f32>::from(&model.sample(&rows.z, 20_000, 7).unwrap().view([-1]));
    let n = draws.len() as f64;
    let mean = draws.iter().map(|&v| v as f64).sum::<f64>() / n;
    let var = draws
        .iter()
        .map(|&v| (v as f64 - mean).powi(2))
        .sum::<f64>()
        / n;
    assert!((mean - 0.25).abs() < 0.05, "mean {mean}");
    assert!((var - 2.5).abs() < 0.15, "variance {var}");
    // The same seed gives the same draws.
    let draw = || model.sample(&rows.z, 10, 7).unwrap();
    assert!(draw().equal(&draw()));
}

#[test]
fn the_folds_cover_every_row_once_in_order() {
    for (n, parts) in [(10, 2), (11, 3), (5, 5), (1000, 7)] {
        let b = bounds(n, parts);
        assert_eq!(b.len() as i64, parts + 1);
        assert_eq!((b[0], b[parts as usize]), (0, n));
        let lens: Vec<i64> = b.windows(2).map(|w| w[1] - w[0]).collect();
        assert!(lens.iter().all(|&l| l == n / parts || l == n / parts + 1));
    }
}

#[test]
fn outside_a_fold_are_the_other_rows_in_order() {
    let n = 5;
    let z: Vec<f32> = (0..n).map(|i| i as f32).collect();
    let rows = Rows {
        z: Tensor::of_slice(&z).view([n, 1]),
        obs: Tensor::of_slice(&z).view([n, 1]) * 10.0,
        act: Tensor::of_slice(&z).view([n, 1]) * -1.0,
        expert: None,
    };
    let rest = outside(&rows, 1, 3);
    assert_eq!(Vec::<f32>::from(&rest.z.view([-1])), [0.0, 3.0, 4.0]);
    assert_eq!(Vec::<f32>::from(&rest.obs.view([-1])), [0.0, 30.0, 40.0]);
    assert_eq!(Vec::<f32>::from(&rest.act.view([-1])), [0.0, -3.0, -4.0]);
    assert_eq!(outside(&rows, 0, 5).len(), 0);
}
