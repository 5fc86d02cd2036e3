//! The linear-quadratic system of the paper's appendix B.3, a "sliding brick on a frozen
//! lake": `x_{t+1} = A x_t + B a_t` with `x = (position, velocity)`,
//! `A = [[1, dt], [0, 1]]`, `B = [dt^2 / 2, dt]`, cost `x'Qx + a'Ra`, Q = I, R = 0.1,
//! dt = 0.1. Its optimal controller `a = K* x` comes from the discrete algebraic Riccati
//! equation, so learners can be compared against a known truth.

use nalgebra::{Matrix1, Matrix2, RowVector2, Vector2};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};
use serde::{Deserialize, Serialize};

use super::{Env, EnvName, EnvSpec, Reward, Step};
use crate::error::Result;
use crate::files::short_hash;
use crate::sim::SimState;

/// The LQG system's constants.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct LqgConfig {
    /// Time step in seconds.
    pub dt: f64,
    /// State cost weight (Q = q I).
    pub q: f64,
    /// Action cost weight (R).
    pub r: f64,
    /// Episode length in steps.
    pub max_steps: usize,
    /// Standard deviation of each initial state component.
    pub init_std: f64,
}

impl Default for LqgConfig {
    fn default() -> Self {
        LqgConfig {
            dt: 0.1,
            q: 1.0,
            r: 0.1,
            max_steps: 200,
            init_std: 1.0,
        }
    }
}

/// Bound of the (effectively unbounded) action box.
const ACTION_BOUND: f64 = 1e6;

impl LqgConfig {
    /// The dynamics matrix A.
    pub fn a(&self) -> Matrix2<f64> {
        Matrix2::new(1.0, self.dt, 0.0, 1.0)
    }

    /// The input matrix B.
    pub fn b(&self) -> Vector2<f64> {
        Vector2::new(0.5 * self.dt * self.dt, self.dt)
    }

    /// The optimal gain K* (a = K* x), by iterating the discrete Riccati equation
    /// `P = Q + A'PA - A'PB (R + B'PB)^-1 B'PA` to a fixed point.
    pub fn optimal_gain(&self) -> RowVector2<f64> {
        let (a, b) = (self.a(), self.b());
        let q = Matrix2::identity() * self.q;
        let r = Matrix1::new(self.r);
        let mut p = q;
        for _ in 0..100_000 {
            let s = r + b.transpose() * p * b;
            let gain = s[0].recip() * (b.transpose() * p * a);
            let next = q + a.transpose() * p * a - a.transpose() * p * b * gain;
            let done = (next - p).abs().max() < 1e-13 * (1.0 + p.abs().max());
            p = next;
            if done {
                break;
            }
        }
        let s = r + b.transpose() * p * b;
        -(b.transpose() * p * a) / s[0]
    }

    /// The closed-loop matrix `A + B K*`.
    pub fn closed_loop(&self) -> Matrix2<f64> {
        self.a() + self.b() * self.optimal_gain()
    }
}

/// The LQG system as an [`Env`]. Its state is stored in the shared [`SimState`] layout:
/// qpos = [position], qvel = [velocity], ctrl = [last action].
pub struct Lqg {
    config: LqgConfig,
    spec: EnvSpec,
    x: Vector2<f64>,
    last_action: f64,
    steps: usize,
}

impl Lqg {
    /// The system with the given constants.
    pub fn new(config: LqgConfig) -> Self {
        let hash = short_hash(
            serde_json::to_string(&config)
                .expect("config serialises")
                .as_bytes(),
        );
        let spec = EnvSpec {
            name: EnvName::Lqg,
            obs_dim: 2,
            act_dim: 1,
            dt: config.dt,
            frame_skip: 1,
            act_low: vec![-ACTION_BOUND],
            act_high: vec![ACTION_BOUND],
            max_steps: config.max_steps,
            model_hash: hash,
            ctrl_cost: config.r,
            obs_names: vec!["position".into(), "velocity".into()],
            act_names: vec!["force".into()],
        };
        Lqg {
            config,
            spec,
            x: Vector2::zeros(),
            last_action: 0.0,
            steps: 0,
        }
    }

    /// The system's constants.
    pub fn config(&self) -> &LqgConfig {
        &self.config
    }
}

impl Env for Lqg {
    fn spec(&self) -> &EnvSpec {
        &self.spec
    }

    fn reset(&mut self, seed: u64) -> Result<Vec<f64>> {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let std = self.config.init_std;
        let mut draw = || std * Distribution::<f64>::sample(&StandardNormal, &mut rng);
        self.x = Vector2::new(draw(), draw());
        self.last_action = 0.0;
        self.steps = 0;
        Ok(self.observe())
    }

    fn step(&mut self, action: &[f64]) -> Result<Step> {
        self.spec.check_action(action)?;
        let a = action[0].clamp(-ACTION_BOUND, ACTION_BOUND);
        let state_cost = self.config.q * self.x.norm_squared();
        self.x = self.config.a() * self.x + self.config.b() * a;
        self.last_action = a;
        self.steps += 1;
        if !self.x.iter().all(|v| v.is_finite()) {
            return Err(crate::Error::Invalid("the LQG state is not finite".into()));
        }
        Ok(Step {
            obs: self.observe(),
            reward: Reward {
                forward: -state_cost,
                control: -self.config.r * a * a,
                ..Reward::default()
            },
            terminated: false,
            truncated: self.steps >= self.spec.max_steps,
        })
    }

    fn observe(&self) -> Vec<f64> {
        vec![self.x[0], self.x[1]]
    }

    fn state(&self) -> SimState {
        SimState {
            time: self.steps as f64 * self.config.dt,
            qpos: vec![self.x[0]],
            qvel: vec![self.x[1]],
            act: vec![],
            ctrl: vec![self.last_action],
            qacc_warmstart: vec![0.0],
        }
    }

    fn restore(&mut self, state: &SimState) -> Result<()> {
        state.check_sizes(1, 1, 0, 1)?;
        self.x = Vector2::new(state.qpos[0], state.qvel[0]);
        self.last_action = state.ctrl[0];
        self.steps = (state.time / self.config.dt).round() as usize;
        Ok(())
    }

    /// The brick: a 10 cm cube at x = position, over a strip of ice.
    fn geoms(&self) -> Vec<super::Geom> {
        let identity = [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0];
        let shape = |kind, size, rgba| crate::sim::GeomShape {
            kind,
            size,
            rgba,
            body: 0,
            colored: true,
        };
        vec![
            super::Geom {
                shape: shape(
                    crate::sim::GeomKind::Box,
                    [20.0, 0.5, 0.005],
                    [0.8, 0.9, 1.0, 1.0],
                ),
                position: [0.0, 0.0, -0.005],
                rotation: identity,
            },
            super::Geom {
                shape: shape(crate::sim::GeomKind::Box, [0.05; 3], [0.7, 0.3, 0.2, 1.0]),
                position: [self.x[0], 0.0, 0.05],
                rotation: identity,
            },
        ]
    }

    /// The brick's centre.
    fn root_pose(&self) -> ([f64; 3], [f64; 4]) {
        ([self.x[0], 0.0, 0.05], [1.0, 0.0, 0.0, 0.0])
    }

    fn fork(&self) -> Result<Box<dyn Env>> {
        Ok(Box::new(Lqg::new(self.config.clone())))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn optimal_gain_solves_the_riccati_equation_and_stabilises() {
        let config = LqgConfig::default();
        let k = config.optimal_gain();
        // The closed loop is stable: both eigenvalues inside the unit circle.
        let eig = config.closed_loop().complex_eigenvalues();
        assert!(eig.iter().all(|e| e.norm() < 1.0), "eigenvalues {eig:?}");
        // K* is a local minimum of the infinite-horizon cost: perturbing it costs more.
        let cost = |k: RowVector2<f64>| {
            let mut total = 0.0;
            for x0 in [Vector2::new(1.0, 0.0), Vector2::new(0.0, 1.0)] {
                let mut x = x0;
                for _ in 0..5000 {
                    let a = (k * x)[0];
                    total += x.norm_squared() + config.r * a * a;
                    x = config.a() * x + config.b() * a;
                }
            }
            total
        };
        let best = cost(k);
        for d in [
            RowVector2::new(0.05, 0.0),
            RowVector2::new(-0.05, 0.0),
            RowVector2::new(0.0, 0.05),
            RowVector2::new(0.0, -0.05),
        ] {
            assert!(cost(k + d) > best, "perturbation {d:?} lowered the cost");
        }
    }
}
