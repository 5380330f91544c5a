//! `arm-top` as a library: the monitor's data model ([`model`], from samples alone), the
//! domain's processes' CPU ([`procs`]), the screen of one arm ([`view`]) and of several
//! ([`panels`]), which arms to watch ([`arms`]: `--domain`s or a launch's `arms.json`) and the
//! window as JSON ([`summary`], what a bridge publishes). The process (`main.rs`) attaches to
//! each watched domain as an onlooker, or to a bridge with `--connect`, and redraws once a
//! second.

pub mod arms;
pub mod model;
pub mod panels;
pub mod procs;
pub mod summary;
pub mod view;
