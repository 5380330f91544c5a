//! `arm-top` as a library: the monitor's data model ([`model`], from samples alone), the
//! domain's processes' CPU ([`procs`]), the screen ([`view`]) and the window as JSON
//! ([`summary`], what a bridge publishes). The process (`main.rs`) attaches to a running
//! domain as an onlooker, or to a bridge with `--connect`, and redraws once a second.

pub mod model;
pub mod procs;
pub mod summary;
pub mod view;
