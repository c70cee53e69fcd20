//! The launcher's word that its results subscriber is connected to an agent process's
//! record publisher (`records-connected` in the session folder).
//!
//! iceoryx2 connects a subscriber to a publisher when the subscriber updates its
//! connections while the publisher exists; the samples of a publisher that came and
//! went in between never reach it. An agent process that played its trials before the
//! launcher looked, and ended, would lose its records. So before its first step an
//! agent process waits until the file holds a time (CLOCK_MONOTONIC, [`monotonic_ns`])
//! not before the creation of its publisher: the launcher takes the time, then updates
//! its subscriber's connections, then writes the time (write and rename).

use crate::error::{IpcError, Result};
use crate::session::Session;
use crate::signals::monotonic_ns;
use std::path::PathBuf;

impl Session {
    /// When the launcher last connected its results subscriber to every publisher.
    pub fn records_connected_file(&self) -> PathBuf {
        self.dir().join("records-connected")
    }
}

/// Note that the launcher's results subscriber was connected, by `connect`, to every
/// record publisher that existed when this was called.
pub fn acknowledge_records<E>(
    session: &Session,
    connect: impl FnOnce() -> std::result::Result<(), E>,
) -> Result<()>
where
    E: std::fmt::Debug,
{
    let at = monotonic_ns();
    connect().map_err(crate::error::err("connecting to the record publishers"))?;
    let path = session.records_connected_file();
    let tmp = path.with_extension("tmp");
    std::fs::write(&tmp, format!("{at}\n")).map_err(|e| IpcError::io("writing", &tmp, e))?;
    std::fs::rename(&tmp, &path).map_err(|e| IpcError::io("renaming", &path, e))
}

/// The time of the launcher's last connection to the record publishers (`None`: not
/// yet, or no launcher).
pub fn records_connected_at(session: &Session) -> Option<u64> {
    std::fs::read_to_string(session.records_connected_file())
        .ok()?
        .trim()
        .parse()
        .ok()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn an_acknowledgement_is_not_older_than_what_existed_before_it() {
        let session = Session::new(&format!("ack{}", std::process::id() % 100_000)).unwrap();
        session.create_dir().unwrap();
        assert_eq!(records_connected_at(&session), None);
        let created = monotonic_ns();
        acknowledge_records(&session, || Ok::<(), ()>(())).unwrap();
        assert!(records_connected_at(&session).unwrap() >= created);
        let failed = acknowledge_records(&session, || Err("no"));
        assert!(failed.is_err());
        std::fs::remove_dir_all(session.dir()).unwrap();
    }
}
