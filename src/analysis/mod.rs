//! Measuring: confounding detection (`detect`), the LQG system's kappa study (`kappa`),
//! figures (`plot`), training curves from a log (`curves`), experts under the noise
//! (`profile`) and throughput benchmarks against a baseline measured in the same run
//! (`bench`).

pub mod bench;
pub mod curves;
pub mod detect;
pub mod kappa;
pub mod plot;
pub mod profile;
