//! The error every IPC function returns: one line saying what was being done.

use affectrl_shared::config::ConfigError;
use std::borrow::Cow;
use std::fmt::Debug;
use std::path::PathBuf;
use thiserror::Error;

/// An IPC failure, with what was being done.
#[derive(Debug, Error)]
pub enum IpcError {
    /// An iceoryx2 call failed: what was being done, and iceoryx2's own error (its
    /// error types print with `Debug` only, so the detail is kept as text).
    #[error("{what}: {detail}")]
    Transport {
        what: Cow<'static, str>,
        detail: String,
    },
    /// A file or folder of the session could not be read or written.
    #[error("{what} {}: {source}", path.display())]
    Io {
        what: Cow<'static, str>,
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    /// The session's experiment config did not load or is not valid.
    #[error(transparent)]
    Config(#[from] ConfigError),
    /// SIGINT or SIGTERM arrived while waiting for `0`.
    #[error("stopped while waiting for {0}")]
    Stopped(Cow<'static, str>),
    /// `0` did not happen within the time allowed.
    #[error("{what} did not happen within {timeout:?}")]
    TimedOut {
        what: Cow<'static, str>,
        timeout: std::time::Duration,
    },
    /// A session, one of its files or a message is not what it must be: what is
    /// wrong, and where.
    #[error("{0}")]
    Invalid(String),
}

impl IpcError {
    /// "what path: error" for a failed file operation.
    pub fn io(
        what: impl Into<Cow<'static, str>>,
        path: impl Into<PathBuf>,
        source: std::io::Error,
    ) -> IpcError {
        IpcError::Io {
            what: what.into(),
            path: path.into(),
            source,
        }
    }

    /// Did a stop signal end the wait (rather than a fault)?
    pub fn is_stop(&self) -> bool {
        matches!(self, IpcError::Stopped(_))
    }
}

pub type Result<T> = std::result::Result<T, IpcError>;

/// `map_err` helper for iceoryx2 calls: "what: error". Allocates only when there is an
/// error (it is on the per-step path with a `&'static str`).
pub fn err<E: Debug, W: Into<Cow<'static, str>>>(what: W) -> impl FnOnce(E) -> IpcError {
    move |e| IpcError::Transport {
        what: what.into(),
        detail: format!("{e:?}"),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::error::Error as _;

    #[test]
    fn a_failed_file_operation_keeps_its_cause_and_names_the_file() {
        let e = IpcError::io(
            "reading",
            "/no/such/wait-report.json",
            std::io::Error::from(std::io::ErrorKind::NotFound),
        );
        assert_eq!(
            e.to_string(),
            "reading /no/such/wait-report.json: entity not found"
        );
        let cause = e.source().expect("the io error as the source");
        assert!(cause.downcast_ref::<std::io::Error>().is_some());
    }

    #[test]
    fn a_bad_config_arrives_as_the_config_error_itself() {
        let dir = std::env::temp_dir().join(format!("affectrl-ipc-error-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("config.toml");
        std::fs::write(&path, "[world]\nmap = 3\n").unwrap();
        let session = crate::Session::new("errtest1").unwrap();
        let e = crate::load_config(&session, Some(&path)).unwrap_err();
        assert!(matches!(e, IpcError::Config(_)), "{e:?}");
        assert!(e.to_string().contains("config.toml"), "{e}");
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn a_stop_is_told_apart_from_a_fault() {
        assert!(IpcError::Stopped("the world".into()).is_stop());
        assert!(!err::<_, &'static str>("receiving")(42).is_stop());
        assert_eq!(
            err::<_, &'static str>("receiving")(42).to_string(),
            "receiving: 42"
        );
    }
}
