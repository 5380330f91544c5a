//! The examples of the arm control stack (this package has no library of its own: cargo
//! needs a target besides the examples). Build them with `cargo build --examples`:
//!
//! - `minimal-driver`: a driver on the SDK (`arm_driver::Driver`), the README's `MyArm`;
//! - `pass-through-stage`: a stage (`arm_stage::Stage`) that republishes each estimate, the
//!   fourth process of `config/topology-filter.toml`;
//! - `lockstep-run`: a lockstep run of the paper scenario started and read from Rust.
