//! The integration tests, one binary (it links libtorch and MuJoCo once), a module per
//! topic.

mod cli;
mod common;
mod data;
mod detect;
mod doubil_stability;
mod env;
mod golden;
mod hostile;
mod hostile_two;
mod interop;
mod iv_half_cheetah;
mod kappa;
mod lander;
mod layout;
mod learners;
mod nets;
mod optim;
mod policy_file;
mod recordings_refused;
mod sac;
mod slurm;
mod sweep;
mod train_inputs;
