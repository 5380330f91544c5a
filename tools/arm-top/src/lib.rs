//! `arm-top` as a library: the monitor's data model ([`model`], from samples alone), the
//! domain's processes' CPU ([`procs`]) and the screen ([`view`]). The process (`main.rs`)
//! attaches to a running domain as an onlooker and redraws once a second.

pub mod model;
pub mod procs;
pub mod view;
