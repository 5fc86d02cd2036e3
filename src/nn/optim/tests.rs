//! Unit tests of the optimisers.

use super::*;
use tch::{Device, Kind};

/// One parameter `x` (3 numbers) minimising `|x - c|^2`; returns the store and `x`.
fn quadratic() -> (nn::VarStore, Tensor) {
    let vs = nn::VarStore::new(Device::Cpu);
    let x = vs.root().var("x", &[3], nn::Init::Const(0.0));
    (vs, x)
}

fn grad_step(opt: &mut Adam, x: &Tensor) {
    opt.zero_grad();
    let c = Tensor::of_slice(&[1.0f32, -2.0, 0.5]);
    (x - c).square().sum(Kind::Float).backward();
    opt.step();
}

#[test]
fn adam_first_step_is_lr_times_sign() {
    // With bias correction, Adam's first step is lr * g / (|g| + eps) = lr * sign(g).
    let (vs, x) = quadratic();
    let mut opt = Adam::new(&vs, OAdamConfig::adam(0.1)).unwrap();
    grad_step(&mut opt, &x);
    let got = Vec::<f32>::from(&x);
    for (g, want) in got.iter().zip([0.1f32, -0.1, 0.1]) {
        assert!((g - want).abs() < 1e-6, "{got:?}");
    }
}

#[test]
fn a_parameter_without_gradient_is_left_alone() {
    // Two parameters, the loss sees only `x`: `y` keeps its value, `x` takes Adam's
    // first step (the per-parameter path, as not every gradient is defined).
    let vs = nn::VarStore::new(Device::Cpu);
    let x = vs.root().var("x", &[2], nn::Init::Const(0.0));
    let y = vs.root().var("y", &[2], nn::Init::Const(3.0));
    let mut opt = Adam::new(&vs, OAdamConfig::adam(0.1)).unwrap();
    opt.zero_grad();
    (&x - Tensor::of_slice(&[1.0f32, -1.0]))
        .square()
        .sum(Kind::Float)
        .backward();
    opt.step();
    assert_eq!(Vec::<f32>::from(&y), vec![3.0, 3.0]);
    let got = Vec::<f32>::from(&x);
    assert!(
        (got[0] - 0.1).abs() < 1e-6 && (got[1] + 0.1).abs() < 1e-6,
        "{got:?}"
    );
}

#[test]
fn adam_state_round_trips_through_a_file() {
    let (vs, x) = quadratic();
    let mut opt = Adam::new(&vs, OAdamConfig::adam(0.05)).unwrap();
    for _ in 0..5 {
        grad_step(&mut opt, &x);
    }
    let mut out = TensorsOut::default();
    opt.save(&mut out, "adam");
    let bytes = out.to_bytes().unwrap();
    let file = TensorFile::parse(&bytes).unwrap();
    // A second optimiser restored from the file continues exactly like the first.
    let (vs2, x2) = quadratic();
    tch::no_grad(|| x2.shallow_clone().copy_(&x));
    let mut opt2 = Adam::new(&vs2, OAdamConfig::adam(0.05)).unwrap();
    opt2.load(&file, "adam").unwrap();
    assert_eq!(opt2.steps(), 5);
    for _ in 0..5 {
        grad_step(&mut opt, &x);
        grad_step(&mut opt2, &x2);
    }
    assert_eq!(Vec::<f32>::from(&x), Vec::<f32>::from(&x2));
    // A state for other parameters is refused, and so is another prefix.
    let vs3 = nn::VarStore::new(Device::Cpu);
    let _ = vs3.root().var("y", &[4], nn::Init::Const(0.0));
    let mut opt3 = Adam::new(&vs3, OAdamConfig::adam(0.05)).unwrap();
    let err = opt3.load(&file, "adam").unwrap_err();
    assert!(
        err.contains("tensor adam.m.0 has shape [3], expected [4]"),
        "{err}"
    );
    assert!(opt2.load(&file, "other").is_err());
    assert_eq!(opt3.steps(), 0, "a refused state changes nothing");
}
