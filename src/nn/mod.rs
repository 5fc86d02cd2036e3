//! Neural-network building blocks on libtorch: the MLPs and their initialisation (`nets`),
//! the observation and action scalings around them (`scaling`), and the optimisers
//! (`optim`: Adam and optimistic Adam). Used by the network policy and by every learner.

pub mod nets;
pub mod optim;
pub mod scaling;
