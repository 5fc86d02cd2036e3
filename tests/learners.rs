//! The learners against a known truth: the LQG system, whose expert is the optimal gain
//! K*. With temporally correlated noise BC's linear policy is biased away from K*, while
//! the instrumental-variable learners recover it.

use causil::algos::doubil::{self, Anchors, DoubilConfig, DoubilData};
use causil::algos::{bc, residuil, FitConfig, FitContext, Rows};
use causil::env::lqg::{LqgConfig, LqgExpert};
use causil::env::EnvName;
use causil::net_policy::NetPolicy;
use causil::nets::Normalizer;
use causil::noise::{NoiseConfig, NoiseDims, Tcn};
use causil::policy::Policy;
use causil::rollout::{episode_seeds, run_episode};
use causil::sim::SimState;

struct Data {
    z: Vec<f64>,
    obs: Vec<f64>,
    act: Vec<f64>,
    states: Vec<SimState>,
    n: usize,
}

fn record(episodes: usize, noise: NoiseConfig, seed: u64) -> Data {
    let mut env = EnvName::Lqg.make(None).unwrap();
    let expert = LqgExpert::new(&LqgConfig::default());
    let mut tcn = Tcn::new(noise, 1);
    let h = noise.horizon.max(1);
    let mut data = Data {
        z: vec![],
        obs: vec![],
        act: vec![],
        states: vec![],
        n: 0,
    };
    for e in 0..episodes {
        let mut steps = Vec::new();
        run_episode(
            env.as_mut(),
            &expert,
            &mut tcn,
            episode_seeds(seed, e as u64),
            true,
            &mut |r| {
                steps.push(r);
                Ok(())
            },
        )
        .unwrap();
        for t in h..steps.len() {
            data.z.extend(&steps[t - h].obs);
            data.states.push(steps[t - h].state.clone().unwrap());
            data.obs.extend(&steps[t].obs);
            data.act.extend(&steps[t].action);
            data.n += 1;
        }
    }
    data
}

fn gain(policy: &NetPolicy) -> [f64; 2] {
    let at = |x: [f64; 2]| policy.act(&x)[0];
    let zero = at([0.0, 0.0]);
    [at([1.0, 0.0]) - zero, at([0.0, 1.0]) - zero]
}

#[test]
fn lqg_experiment() {
    let noise = NoiseConfig {
        sigma: 1.0,
        horizon: 1,
        dims: NoiseDims::Shared,
    };
    let train = record(100, noise, 1);
    let val = record(20, noise, 2);
    let normalizer = Normalizer::fit(&train.obs, train.n, 2).unwrap();
    let rows = Rows::new(&train.z, &train.obs, &train.act, train.n, &normalizer);
    let vrows = Rows::new(&val.z, &val.obs, &val.act, val.n, &normalizer);
    let fit = FitConfig {
        steps: 5000,
        batch: 256,
        lr: 1e-2,
        linear: true,
        patience: 0,
        val_every: 500,
        ..FitConfig::default()
    };
    let k_star = LqgExpert::new(&LqgConfig::default()).gain;
    println!("K* = {k_star}");
    let t = std::time::Instant::now();
    let b = bc::train(&rows, &vrows, &fit, "bc", &mut FitContext::quiet()).unwrap();
    let p = NetPolicy::from_mlp(&b.pi, normalizer.clone(), None).unwrap();
    println!(
        "BC gain {:?} {:?} {:.1}s",
        gain(&p),
        b.report,
        t.elapsed().as_secs_f64()
    );
    let env = EnvName::Lqg.make(None).unwrap();
    let t = std::time::Instant::now();
    let d = doubil::train(
        env.as_ref(),
        &DoubilData {
            train: &rows,
            train_anchors: Anchors {
                z_obs: &train.z,
                z_states: &train.states,
            },
            val: &vrows,
            val_anchors: Anchors {
                z_obs: &val.z,
                z_states: &val.states,
            },
            noise,
            normalizer: &normalizer,
        },
        &fit,
        &DoubilConfig {
            anchor: 0.0,
            ..DoubilConfig::default()
        },
        &mut FitContext::quiet(),
    )
    .unwrap();
    let p = NetPolicy::from_mlp(&d.trained.pi, normalizer.clone(), None).unwrap();
    println!(
        "DoubIL gain {:?} {:?} noise {:?} {:.1}s",
        gain(&p),
        d.trained.report,
        d.noise,
        t.elapsed().as_secs_f64()
    );
    let t = std::time::Instant::now();
    let r = residuil::train(
        &rows,
        &vrows,
        &fit,
        &residuil::ResiduilConfig {
            game_lr: 1e-3,
            bc_reg: 0.0,
            adversary_hidden: vec![],
            ..Default::default()
        },
        &mut FitContext::quiet(),
    )
    .unwrap();
    let p = NetPolicy::from_mlp(&r.pi, normalizer.clone(), None).unwrap();
    println!(
        "ResiduIL gain {:?} {:?} {:.1}s",
        gain(&p),
        r.report,
        t.elapsed().as_secs_f64()
    );
}
