//! Optimistic Adam: the update rule, the bilinear game, and the bookkeeping.

use causil::nn::nets::{Mlp, NetConfig};
use causil::nn::optim::{Adam, DecayMode, OAdam, OAdamConfig};
use causil::tensors::{TensorFile, TensorsOut};
use tch::{nn, Device, Kind, Tensor};

/// How both players of the bilinear game update.
enum Players {
    /// Simultaneous gradient descent (x) and ascent (y) with a fixed learning rate.
    Gda(f64),
    /// One OAdam per player.
    OAdam(OAdamConfig),
}

/// Distances from the origin after each step of the game `min_x max_y x*y` from (1, 1),
/// both players updated simultaneously from the same point.
fn bilinear(steps: usize, players: Players) -> Vec<f64> {
    let vx = nn::VarStore::new(Device::Cpu);
    let vy = nn::VarStore::new(Device::Cpu);
    let mut x = vx.root().var("x", &[1], nn::Init::Const(1.0));
    let mut y = vy.root().var("y", &[1], nn::Init::Const(1.0));
    let mut oadam = match players {
        Players::OAdam(config) => Some((
            OAdam::new(&vx, config).expect("config"),
            OAdam::new(&vy, config).expect("config"),
        )),
        Players::Gda(_) => None,
    };
    (0..steps)
        .map(|_| {
            x.zero_grad();
            y.zero_grad();
            (&x * &y).sum(Kind::Float).backward();
            tch::no_grad(|| {
                // y maximises: ascend its gradient.
                let _ = y.grad().neg_();
                match (&mut oadam, &players) {
                    (Some((ox, oy)), _) => {
                        ox.step();
                        oy.step();
                    }
                    (None, Players::Gda(lr)) => {
                        x -= x.grad() * *lr;
                        y -= y.grad() * *lr;
                    }
                    (None, Players::OAdam(_)) => unreachable!("OAdam players are built"),
                }
            });
            x.double_value(&[0]).hypot(y.double_value(&[0]))
        })
        .collect()
}

#[test]
fn gradient_descent_ascent_spirals_out_where_oadam_converges() {
    let lr = 0.05;
    let start = 2f64.sqrt();
    // Plain simultaneous GDA: |z| grows by sqrt(1 + lr^2) per step, to about 17.
    let gda = bilinear(2000, Players::Gda(lr));
    assert!(
        gda[1999] > 10.0 && gda[1999] > gda[999] && gda[999] > start,
        "GDA spirals outward: |z| {start:.3} -> {:.3} -> {:.3}",
        gda[999],
        gda[1999]
    );

    // OAdam with a slow second moment converges to the equilibrium.
    let smooth = bilinear(
        2000,
        Players::OAdam(OAdamConfig {
            lr,
            betas: (0.0, 0.999),
            ..OAdamConfig::default()
        }),
    );
    assert!(
        smooth[1999] < 1e-3,
        "OAdam (0, 0.999): |z| = {}",
        smooth[1999]
    );

    // The paper's betas make the step nearly lr * sign(g): OAdam settles into an O(lr)
    // neighbourhood of the equilibrium and stays there.
    let paper = bilinear(
        2000,
        Players::OAdam(OAdamConfig {
            lr,
            ..OAdamConfig::default()
        }),
    );
    let late_max = paper[1500..].iter().cloned().fold(0.0, f64::max);
    assert!(
        late_max < 3.0 * lr,
        "OAdam (0, 0.01): max |z| over the last 500 steps = {late_max}"
    );
}

#[test]
fn update_rule_matches_a_hand_computation() {
    // theta = 0.5 (p - 3)^2, g = p - 3; Adam-style betas so both moments matter.
    let config = OAdamConfig {
        lr: 0.1,
        betas: (0.9, 0.999),
        eps: 1e-8,
        weight_decay: 0.01,
        ..OAdamConfig::default()
    };
    let vs = nn::VarStore::new(Device::Cpu);
    let p = vs.root().var("p", &[1], nn::Init::Const(0.5));
    let mut opt = OAdam::new(&vs, config).expect("config");
    let (mut q, mut m, mut v, mut prev) = (0.5f64, 0.0, 0.0, 0.0);
    for t in 1..=20 {
        opt.zero_grad();
        ((&p - 3.0).square() * 0.5).sum(Kind::Float).backward();
        opt.step();
        let g = (q - 3.0) + config.weight_decay * q;
        m = 0.9 * m + 0.1 * g;
        v = 0.999 * v + 0.001 * g * g;
        let m_hat = m / (1.0 - 0.9f64.powi(t));
        let v_hat = v / (1.0 - 0.999f64.powi(t));
        let s = m_hat / (v_hat.sqrt() + config.eps);
        q -= config.lr * (2.0 * s - prev);
        prev = s;
        let got = p.double_value(&[0]);
        assert!((got - q).abs() < 1e-5, "step {t}: torch {got}, by hand {q}");
    }
}

#[test]
fn adam_matches_torchs_adam_and_adamw_with_and_without_clipping() {
    // The same network, data and settings through torch's own optimisers (tch's
    // nn::adam = torch Adam with L2 decay, nn::adamw = AdamW) and through ours: after 40
    // steps every parameter agrees to float rounding.
    use tch::nn::{Module, OptimizerConfig};
    let (x, y) = regression_data();
    for (mode, clip) in [
        (DecayMode::L2, 0.0),
        (DecayMode::Decoupled, 0.0),
        (DecayMode::L2, 0.05),
        (DecayMode::Decoupled, 0.05),
    ] {
        let net = |vs: &nn::VarStore| {
            tch::manual_seed(3);
            nn::seq()
                .add(nn::linear(vs.root() / "a", 4, 16, Default::default()))
                .add_fn(|h| h.relu())
                .add(nn::linear(vs.root() / "b", 16, 2, Default::default()))
        };
        let (vs_torch, mut vs_ours) = (
            nn::VarStore::new(Device::Cpu),
            nn::VarStore::new(Device::Cpu),
        );
        let (net_torch, net_ours) = (net(&vs_torch), net(&vs_ours));
        // The same weights in both, whatever other tests draw from torch's global
        // generator meanwhile (the tests share one process).
        vs_ours.copy(&vs_torch).expect("same variables");
        let (lr, wd) = (1e-2, 0.1);
        let mut torch_opt = match mode {
            DecayMode::L2 => nn::adam(0.9, 0.999, wd).build(&vs_torch, lr),
            DecayMode::Decoupled => nn::adamw(0.9, 0.999, wd).build(&vs_torch, lr),
        }
        .expect("torch optimiser");
        let config = OAdamConfig {
            weight_decay: wd,
            decay_mode: mode,
            clip_norm: clip,
            ..OAdamConfig::adam(lr)
        };
        let mut ours = Adam::new(&vs_ours, config).expect("config");
        for _ in 0..40 {
            let loss = (net_torch.forward(&x) - &y).square().mean(Kind::Float);
            if clip > 0.0 {
                torch_opt.backward_step_clip_norm(&loss, clip);
            } else {
                torch_opt.backward_step(&loss);
            }
            ours.backward_step(&(net_ours.forward(&x) - &y).square().mean(Kind::Float));
        }
        let (a, b) = (vs_torch.variables(), vs_ours.variables());
        for (name, t) in &a {
            let diff = (t - &b[name]).abs().max().double_value(&[]);
            assert!(
                diff < 1e-5,
                "{mode:?} clip {clip}: {name} differs by {diff}"
            );
        }
    }
}

#[test]
fn clipping_bounds_the_first_step() {
    // Adam's first step is lr * sign(g) whatever the gradient's scale, so the clipping
    // shows in the moments: read them from a saved state.
    let vs = nn::VarStore::new(Device::Cpu);
    let p = vs.root().var("p", &[2], nn::Init::Const(0.0));
    let config = OAdamConfig {
        clip_norm: 0.5,
        ..OAdamConfig::adam(0.1)
    };
    let mut opt = Adam::new(&vs, config).expect("config");
    // g = p - c = (-3, -4): norm 5, clipped to 0.5.
    let c = Tensor::of_slice(&[3.0f32, 4.0]);
    opt.backward_step(&((&p - &c).square() * 0.5).sum(Kind::Float));
    let mut out = TensorsOut::default();
    opt.save(&mut out, "adam");
    let bytes = out.to_bytes().expect("save");
    let m = TensorFile::parse(&bytes)
        .and_then(|file| file.values::<f32>("adam.m.0", &[2]))
        .expect("m.0");
    // m = (1 - 0.9) * g_clipped = 0.1 * (-0.3, -0.4).
    assert!(
        (m[0] + 0.03).abs() < 1e-6 && (m[1] + 0.04).abs() < 1e-6,
        "{m:?}"
    );
    let got = Vec::<f32>::from(&p);
    assert!(
        (got[0] - 0.1).abs() < 1e-6 && (got[1] - 0.1).abs() < 1e-6,
        "{got:?}"
    );
}

/// A small regression problem: `(inputs 64 x 4, targets 64 x 2)`.
fn regression_data() -> (Tensor, Tensor) {
    tch::manual_seed(7);
    let x = Tensor::randn(&[64, 4], (Kind::Float, Device::Cpu));
    let w = Tensor::randn(&[4, 2], (Kind::Float, Device::Cpu));
    let y = x.matmul(&w).tanh();
    (x, y)
}

#[test]
fn zero_learning_rate_changes_nothing() {
    let (x, y) = regression_data();
    let vs = nn::VarStore::new(Device::Cpu);
    let net = Mlp::new(&vs.root(), 4, 2, &NetConfig::default()).expect("net");
    let before: Vec<Tensor> = vs.trainable_variables().iter().map(|t| t.copy()).collect();
    let config = OAdamConfig {
        lr: 0.0,
        weight_decay: 0.1,
        ..OAdamConfig::default()
    };
    let mut opt = OAdam::new(&vs, config).expect("config");
    for _ in 0..10 {
        opt.zero_grad();
        (net.forward(&x) - &y).square().mean(Kind::Float).backward();
        opt.step();
    }
    let grad_norm: f64 = vs
        .trainable_variables()
        .iter()
        .map(|t| t.grad().abs().sum(Kind::Double).double_value(&[]))
        .sum();
    assert!(grad_norm > 0.0, "the loss has a gradient");
    for (b, a) in before.iter().zip(vs.trainable_variables()) {
        assert!(b.equal(&a), "a parameter moved with lr 0");
    }
}

#[test]
fn trains_every_tensor_of_a_multi_parameter_store() {
    let (x, y) = regression_data();
    let vs = nn::VarStore::new(Device::Cpu);
    let config = NetConfig {
        hidden: vec![32, 32],
        ..NetConfig::default()
    };
    let net = Mlp::new(&vs.root(), 4, 2, &config).expect("net");
    let before: Vec<Tensor> = vs.trainable_variables().iter().map(|t| t.copy()).collect();
    let mut opt = OAdam::new(
        &vs,
        OAdamConfig {
            lr: 1e-3,
            betas: (0.9, 0.999),
            ..OAdamConfig::default()
        },
    )
    .expect("config");
    assert_eq!(opt.len(), 6, "three layers of weight and bias");
    let loss = |net: &Mlp| (net.forward(&x) - &y).square().mean(Kind::Float);
    let initial = loss(&net).double_value(&[]);
    for _ in 0..500 {
        opt.zero_grad();
        loss(&net).backward();
        opt.step();
    }
    let trained = loss(&net).double_value(&[]);
    assert!(
        trained < initial / 10.0,
        "loss {initial} -> {trained}: not a tenth"
    );
    for (b, a) in before.iter().zip(vs.trainable_variables()) {
        assert!(!b.equal(&a), "a parameter tensor never moved");
    }
}

#[test]
fn weight_decay_pulls_parameters_without_a_loss_gradient() {
    let vs = nn::VarStore::new(Device::Cpu);
    let p = vs.root().var("p", &[3], nn::Init::Const(2.0));
    let mut opt = OAdam::new(
        &vs,
        OAdamConfig {
            lr: 0.01,
            weight_decay: 1e-2,
            ..OAdamConfig::default()
        },
    )
    .expect("config");
    for _ in 0..10 {
        opt.zero_grad();
        (&p * 0.0).sum(Kind::Float).backward();
        opt.step();
    }
    // The step is about lr * sign(theta) per iteration (2 s_t - s_{t-1} = s once steady).
    let got = p.double_value(&[0]);
    assert!((got - (2.0 - 0.11)).abs() < 1e-3, "p = {got}");
}

#[test]
fn bad_configs_are_refused() {
    let vs = nn::VarStore::new(Device::Cpu);
    for (config, needle) in [
        (
            OAdamConfig {
                betas: (0.0, 1.0),
                ..OAdamConfig::default()
            },
            "betas",
        ),
        (
            OAdamConfig {
                lr: -1.0,
                ..OAdamConfig::default()
            },
            "learning rate",
        ),
        (
            OAdamConfig {
                eps: 0.0,
                ..OAdamConfig::default()
            },
            "eps",
        ),
        (
            OAdamConfig {
                weight_decay: f64::NAN,
                ..OAdamConfig::default()
            },
            "weight decay",
        ),
    ] {
        let err = OAdam::new(&vs, config).err().expect("refused").to_string();
        assert!(err.contains(needle), "{err:?} should mention {needle}");
    }
    let paper = OAdamConfig::default();
    assert_eq!(
        (paper.lr, paper.betas),
        (5e-5, (0.0, 0.01)),
        "paper defaults"
    );
}
