//! The `kubi` binary's command groups: each file parses one group's arguments, calls the
//! library (or a crate) and prints what it returns. No logic of its own beyond printing.

pub mod collect;
pub mod demo;
pub mod link_check;
pub mod operator;
pub mod policy;
pub mod record;
pub mod robot;

/// A [`kubi::Stop`] that Ctrl-C sets (one listener for the whole command, so a press between
/// the runs of an evaluation is not lost).
pub fn ctrl_c_stop() -> kubi::Stop {
    let stop = kubi::Stop::new();
    let flag = stop.clone();
    tokio::spawn(async move {
        if tokio::signal::ctrl_c().await.is_ok() {
            flag.set();
        }
    });
    stop
}
