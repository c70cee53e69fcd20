//! What a restarted affect process needs to answer as the dead one would have:
//! - the affect journal (`affect-journal` in the session folder): every view the
//!   session's affect process showed a deterministic source, in order, each written
//!   (one `write`, so it survives the death of the process) before the source sees it.
//!   A restart shows the same views to fresh sources and so rebuilds their state (a
//!   noisy tutor's generator and delay queue, a faces draw, a replay's position);
//! - the latest views (`latest-views`): per agent the newest view the world published,
//!   written before it is published. A view that reached a process that died before
//!   reading it is read from here (an agent has at most one view waiting for its
//!   answer: it waits for the answer before its next step).
//!
//! A record is the view's fields, little-endian, and a checksum; a torn record at the
//! end of the journal (a death in the middle of a write) is dropped.

use crate::error::{IpcError, Result};
use crate::session::Session;
use affectrl_shared::messages::{View, ViewMsg, VIEW_FILE_BYTES};
use std::fs::{File, OpenOptions};
use std::io::Write;
use std::os::unix::fs::FileExt;
use std::path::{Path, PathBuf};

/// Bytes of a record's fields: the view's, then run, crossing and lineage.
const VIEW_BYTES: usize = VIEW_FILE_BYTES + 8;
/// Bytes of a record: the view and its checksum.
pub const RECORD_BYTES: usize = VIEW_BYTES + 8;

impl Session {
    /// The affect journal of the session's affect process.
    pub fn affect_journal_file(&self) -> PathBuf {
        self.dir().join("affect-journal")
    }

    /// What the affect sources of runs that go on from a checkpoint were shown before
    /// it (written by the launcher at the start of the session, journal records).
    pub fn affect_prelude_file(&self) -> PathBuf {
        self.dir().join("affect-prelude")
    }

    /// The newest published view of each agent.
    pub fn latest_views_file(&self) -> PathBuf {
        self.dir().join("latest-views")
    }
}

/// FNV-1a of `bytes`, never 0 (a slot of zeros is empty).
fn checksum(bytes: &[u8]) -> u64 {
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    for &b in bytes {
        h ^= u64::from(b);
        h = h.wrapping_mul(0x0000_0100_0000_01b3);
    }
    h | 1
}

/// The record of view `m`.
pub fn encode(m: &ViewMsg) -> [u8; RECORD_BYTES] {
    let mut b = [0u8; RECORD_BYTES];
    b[..VIEW_FILE_BYTES].copy_from_slice(&m.view.to_le_bytes());
    b[48..52].copy_from_slice(&m.run.to_le_bytes());
    b[52] = m.crossing;
    b[53] = m.lineage;
    let sum = checksum(&b[..VIEW_BYTES]);
    b[VIEW_BYTES..].copy_from_slice(&sum.to_le_bytes());
    b
}

/// The view of a record, `None` if its checksum does not match (torn or empty).
pub fn decode(b: &[u8]) -> Option<ViewMsg> {
    if b.len() != RECORD_BYTES {
        return None;
    }
    let sum = u64::from_le_bytes(b[VIEW_BYTES..].try_into().expect("8 bytes"));
    if sum != checksum(&b[..VIEW_BYTES]) {
        return None;
    }
    let u32_at = |i: usize| u32::from_le_bytes(b[i..i + 4].try_into().expect("4 bytes"));
    let view: &[u8; VIEW_FILE_BYTES] = b[..VIEW_FILE_BYTES].try_into().expect("48 bytes");
    Some(ViewMsg {
        view: View::from_le_bytes(view),
        run: u32_at(48),
        crossing: b[52],
        lineage: b[53],
        _pad: [0; 2],
    })
}

/// Write `views` as a file of journal records (whole: a temporary file and a rename).
pub fn write_views(path: &Path, views: &[ViewMsg]) -> Result<()> {
    let mut bytes = Vec::with_capacity(views.len() * RECORD_BYTES);
    for v in views {
        bytes.extend_from_slice(&encode(v));
    }
    let tmp = path.with_extension("tmp");
    std::fs::write(&tmp, &bytes).map_err(|e| IpcError::io("writing", &tmp, e))?;
    std::fs::rename(&tmp, path).map_err(|e| IpcError::io("renaming", path, e))
}

/// The views of a file of journal records, in order (none if it does not exist; a torn
/// last record is dropped).
pub fn read_views(path: &Path) -> Result<Vec<ViewMsg>> {
    let bytes = match std::fs::read(path) {
        Ok(b) => b,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(Vec::new()),
        Err(e) => return Err(IpcError::io("reading", path, e)),
    };
    Ok(bytes.chunks(RECORD_BYTES).map_while(decode).collect())
}

/// The affect journal, open for appending.
pub struct Journal {
    file: File,
    path: PathBuf,
}

impl Journal {
    /// Open (or create) the journal at `path`; returns it and the views it holds, in
    /// order. A torn last record is cut off.
    pub fn open(path: &Path) -> Result<(Journal, Vec<ViewMsg>)> {
        let bytes = match std::fs::read(path) {
            Ok(b) => b,
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => Vec::new(),
            Err(e) => return Err(IpcError::io("reading", path, e)),
        };
        let mut views = Vec::with_capacity(bytes.len() / RECORD_BYTES);
        for record in bytes.chunks(RECORD_BYTES) {
            match decode(record) {
                Some(v) => views.push(v),
                None => break,
            }
        }
        let file = OpenOptions::new()
            .create(true)
            .truncate(false)
            .write(true)
            .open(path)
            .map_err(|e| IpcError::io("opening", path, e))?;
        let whole = (views.len() * RECORD_BYTES) as u64;
        file.set_len(whole)
            .map_err(|e| IpcError::io("cutting a torn record off", path, e))?;
        let mut journal = Journal {
            file,
            path: path.to_path_buf(),
        };
        use std::io::Seek;
        journal
            .file
            .seek(std::io::SeekFrom::Start(whole))
            .map_err(|e| IpcError::io("seeking in", path, e))?;
        Ok((journal, views))
    }

    /// Append view `m` (one write: the kernel has it once this returns).
    pub fn append(&mut self, m: &ViewMsg) -> Result<()> {
        self.file
            .write_all(&encode(m))
            .map_err(|e| IpcError::io("writing", &self.path, e))
    }
}

/// The world's side of the latest views: one slot per agent in one file of the session.
pub struct LatestViews {
    file: File,
    path: PathBuf,
}

impl LatestViews {
    pub fn open(session: &Session) -> Result<LatestViews> {
        let path = session.latest_views_file();
        let file = OpenOptions::new()
            .create(true)
            .truncate(false)
            .write(true)
            .open(&path)
            .map_err(|e| IpcError::io("opening", &path, e))?;
        Ok(LatestViews { file, path })
    }

    /// Note `m` as the newest view of its agent (before it is published).
    pub fn write(&self, m: &ViewMsg) -> Result<()> {
        let offset = u64::from(m.view.agent) * RECORD_BYTES as u64;
        self.file
            .write_all_at(&encode(m), offset)
            .map_err(|e| IpcError::io("writing", &self.path, e))
    }
}

/// The newest published view of each of `agents` agents (`None`: none yet, or a slot
/// being written).
pub fn read_latest_views(session: &Session, agents: u32) -> Result<Vec<Option<ViewMsg>>> {
    let path = session.latest_views_file();
    let bytes = match std::fs::read(&path) {
        Ok(b) => b,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => Vec::new(),
        Err(e) => return Err(IpcError::io("reading", &path, e)),
    };
    Ok((0..agents as usize)
        .map(|k| {
            bytes
                .get(k * RECORD_BYTES..(k + 1) * RECORD_BYTES)
                .and_then(decode)
                .filter(|v| v.view.agent as usize == k)
        })
        .collect())
}

#[cfg(test)]
mod tests {
    use super::*;
    use affectrl_shared::messages::PoseMsg;

    fn view(seq: u64, agent: u32) -> ViewMsg {
        ViewMsg {
            view: View {
                seq,
                agent,
                trial: 3,
                step: 17,
                action: 2,
                food: 0,
                social_on: 1,
                _pad: 0,
                before: PoseMsg {
                    x: 1.5,
                    y: -2.25,
                    heading: 7,
                    _pad: [0; 3],
                },
                after: PoseMsg {
                    x: 1.75,
                    y: -2.0,
                    heading: 8,
                    _pad: [0; 3],
                },
            },
            run: 4,
            crossing: 1,
            lineage: 2,
            _pad: [0; 2],
        }
    }

    #[test]
    fn a_record_round_trips_and_a_damaged_one_is_refused() {
        let v = view(9, 1);
        let mut b = encode(&v);
        assert_eq!(decode(&b), Some(v));
        b[13] ^= 1;
        assert_eq!(decode(&b), None);
        assert_eq!(decode(&[0u8; RECORD_BYTES]), None);
    }

    #[test]
    fn the_journal_keeps_whole_records_and_cuts_a_torn_one() {
        let dir = std::env::temp_dir().join(format!("affectrl-journal-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("j");
        let _ = std::fs::remove_file(&path);
        let (mut j, old) = Journal::open(&path).unwrap();
        assert!(old.is_empty());
        j.append(&view(1, 0)).unwrap();
        j.append(&view(2, 0)).unwrap();
        drop(j);
        // A death in the middle of the third write.
        let mut f = OpenOptions::new().append(true).open(&path).unwrap();
        f.write_all(&encode(&view(3, 0))[..20]).unwrap();
        let (mut j, old) = Journal::open(&path).unwrap();
        assert_eq!(old, vec![view(1, 0), view(2, 0)]);
        j.append(&view(4, 0)).unwrap();
        let (_, all) = Journal::open(&path).unwrap();
        assert_eq!(all, vec![view(1, 0), view(2, 0), view(4, 0)]);
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
