//! SAC's gradient step: the actor's reparameterised sample, the twin critics' target, the
//! losses of the critics, the actor and the temperature, and the target networks' update
//! (the equations of the module doc).

use super::*;

impl Sac {
    /// `(y, log pi(y|s))` for observations `obs` (B x obs_dim) and noise `eps` (B x A):
    /// `y` is B x A, the log-probability B x 1.
    fn sample_pi(&self, obs: &Tensor, eps: &Tensor) -> (Tensor, Tensor) {
        let a = self.spec.act_dim as i64;
        let out = self.actor.forward(obs);
        let mu = out.narrow(1, 0, a);
        let log_std = out.narrow(1, a, a).clamp(LOG_STD_MIN, LOG_STD_MAX);
        let u = &mu + log_std.exp() * eps;
        let y = u.tanh();
        // ln(1 - tanh(u)^2) = 2 (ln 2 - u - softplus(-2u)), stable for large |u|.
        let log_det = (std::f64::consts::LN_2 - &u - (&u * -2.0).softplus()) * 2.0;
        let log_gauss = eps.square() * -0.5 - &log_std - 0.5 * (2.0 * std::f64::consts::PI).ln();
        let logp = (log_gauss - log_det).sum_dim_intlist(Some(&[1i64][..]), true, Kind::Float);
        (y, logp)
    }

    /// `min(Q_1, Q_2)` of `nets` at `(s, y)`: B x 1.
    fn min_q(nets: &[Mlp; 2], obs: &Tensor, y: &Tensor) -> Tensor {
        let sa = Tensor::cat(&[obs, y], 1);
        nets[0].forward(&sa).minimum(&nets[1].forward(&sa))
    }

    /// One gradient step on a fresh minibatch.
    pub(super) fn update(&mut self) -> Result<UpdateStats> {
        let t0 = Instant::now();
        let (o, a) = (self.spec.obs_dim as i64, self.spec.act_dim as i64);
        let b = self.config.batch;
        let n = self.replay.len();
        self.idx.clear();
        for _ in 0..b {
            self.idx.push(self.rng.gen_range(0..n));
        }
        self.replay.gather(&self.idx, &mut self.batch);
        for _ in 0..2 * b * a as usize {
            self.batch.eps.push(self.rng.sample(StandardNormal));
        }
        let bt = b as i64;
        let obs = Tensor::of_slice(&self.batch.obs).view([bt, o]);
        let act = Tensor::of_slice(&self.batch.act).view([bt, a]);
        let reward = Tensor::of_slice(&self.batch.reward).view([bt, 1]);
        let next_obs = Tensor::of_slice(&self.batch.next_obs).view([bt, o]);
        let not_done = 1.0 - Tensor::of_slice(&self.batch.done).view([bt, 1]);
        let eps = Tensor::of_slice(&self.batch.eps).view([2, bt, a]);
        let t1 = Instant::now();

        // Temperature, with the actor's sample of this step.
        let (y_pi, logp_pi) = self.sample_pi(&obs, &eps.get(0));
        let logp_detached = logp_pi.detach();
        let alpha = self.log_alpha.exp().detach();
        let target_entropy = -(a as f64);
        let alpha_loss = -(&self.log_alpha * (&logp_detached + target_entropy)).mean(Kind::Float);
        self.alpha_opt.zero_grad();
        alpha_loss.backward();
        self.alpha_opt.step();
        let t2 = Instant::now();

        // Critics.
        let q_hat = tch::no_grad(|| {
            let (y_next, logp_next) = self.sample_pi(&next_obs, &eps.get(1));
            let q_next = Self::min_q(&self.targets, &next_obs, &y_next) - &alpha * logp_next;
            reward + not_done * q_next * self.config.gamma
        });
        let sa = Tensor::cat(&[&obs, &act], 1);
        let q1 = self.critics[0].forward(&sa);
        let q2 = self.critics[1].forward(&sa);
        let critic_loss = (q1.mse_loss(&q_hat, tch::Reduction::Mean)
            + q2.mse_loss(&q_hat, tch::Reduction::Mean))
            * 0.5;
        self.critic_opt.zero_grad();
        critic_loss.backward();
        self.critic_opt.step();
        let t3 = Instant::now();

        // Actor, through the updated critics (whose weights need no gradient here).
        set_requires_grad(&self.critic_vs, false);
        let q_pi = Self::min_q(&self.critics, &obs, &y_pi);
        let actor_loss = (&alpha * &logp_pi - q_pi).mean(Kind::Float);
        self.actor_opt.zero_grad();
        actor_loss.backward();
        self.actor_opt.step();
        set_requires_grad(&self.critic_vs, true);
        let t4 = Instant::now();

        tch::no_grad(|| {
            for (target, source) in &mut self.polyak_pairs {
                let _ = target.lerp_(source, self.config.tau);
            }
        });
        let t5 = Instant::now();
        self.updates += 1;
        let timings = &mut self.timings;
        timings.sample_s += (t1 - t0).as_secs_f64();
        timings.alpha_s += (t2 - t1).as_secs_f64();
        timings.critic_s += (t3 - t2).as_secs_f64();
        timings.actor_s += (t4 - t3).as_secs_f64();
        timings.polyak_s += (t5 - t4).as_secs_f64();
        let stats = UpdateStats {
            critic_loss: critic_loss.double_value(&[]),
            actor_loss: actor_loss.double_value(&[]),
            alpha_loss: alpha_loss.double_value(&[]),
            alpha: alpha.double_value(&[0]),
            entropy: -logp_detached.mean(Kind::Float).double_value(&[]),
            q: q1.detach().mean(Kind::Float).double_value(&[]),
        };
        if ![stats.critic_loss, stats.actor_loss, stats.alpha_loss]
            .iter()
            .all(|v| v.is_finite())
        {
            return Err(Error::Diverged(format!(
                "non-finite loss at gradient step {}: {stats:?}",
                self.updates
            )));
        }
        Ok(stats)
    }
}

/// Sets `requires_grad` on every variable of a store.
fn set_requires_grad(vs: &nn::VarStore, on: bool) {
    for t in vs.trainable_variables() {
        let _ = t.set_requires_grad(on);
    }
}
