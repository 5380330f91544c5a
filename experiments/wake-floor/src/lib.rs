//! The wake-path floor experiment as a library: the wake variants ([`variants`]), the
//! experiment's runs ([`lab`]), syscall counting ([`strace`]) and its report ([`report`]).
//! The binary (`src/main.rs`) is the command line.

pub mod lab;
pub mod report;
pub mod strace;
pub mod variants;
