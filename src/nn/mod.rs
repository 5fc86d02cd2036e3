//! Neural-network building blocks on libtorch: the MLPs with their input normalisers and
//! initialisation (`nets`), and the optimisers (`optim`: Adam and optimistic Adam). Used by
//! the network policy and by every learner.

pub mod nets;
pub mod optim;
