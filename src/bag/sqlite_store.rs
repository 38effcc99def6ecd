//! Reading one sqlite3 (`.db3`) file of a rosbag2 (the Foxy–Humble default storage).
//!
//! Tables used: `topics(id, name, type, serialization_format, …)` and
//! `messages(id, topic_id, timestamp, data)`. Opening reads only the small index
//! `(id, timestamp)` of the wanted topics, sorted by (timestamp, id); payloads are then fetched
//! one row at a time by primary key, so memory holds one message, not the bag. A row that
//! cannot be read is counted and skipped.

use std::collections::HashMap;
use std::path::{Path, PathBuf};

use rusqlite::{Connection, OpenFlags};

use super::{BagError, ReadStats};

/// A topic row of the file.
#[derive(Clone, Debug, PartialEq)]
pub struct SqliteTopic {
    pub id: i64,
    pub name: String,
    pub type_name: String,
    pub serialization_format: String,
}

pub struct SqliteFile {
    path: PathBuf,
    conn: Connection,
    topics: HashMap<i64, SqliteTopic>,
    index: Vec<(i64, i64, i64)>, // (timestamp, id, topic_id)
    next: usize,
    pub stats: ReadStats,
}

impl SqliteFile {
    pub fn open(path: &Path, wanted: Option<&[String]>) -> Result<SqliteFile, BagError> {
        let conn = Connection::open_with_flags(path, OpenFlags::SQLITE_OPEN_READ_ONLY | OpenFlags::SQLITE_OPEN_NO_MUTEX)?;
        let mut topics = HashMap::new();
        {
            let mut st = conn.prepare("SELECT id, name, type, serialization_format FROM topics")?;
            let rows = st.query_map([], |r| {
                Ok(SqliteTopic { id: r.get(0)?, name: r.get(1)?, type_name: r.get(2)?, serialization_format: r.get(3)? })
            })?;
            for t in rows {
                let t = t?;
                topics.insert(t.id, t);
            }
        }
        let ids: Vec<i64> = topics
            .values()
            .filter(|t| wanted.is_none_or(|w| w.iter().any(|n| n == &t.name)))
            .map(|t| t.id)
            .collect();
        let mut index = Vec::new();
        if !ids.is_empty() {
            let list = ids.iter().map(|i| i.to_string()).collect::<Vec<_>>().join(",");
            let mut st = conn.prepare(&format!(
                "SELECT timestamp, id, topic_id FROM messages WHERE topic_id IN ({list}) ORDER BY timestamp, id"
            ))?;
            let rows = st.query_map([], |r| Ok((r.get::<_, i64>(0)?, r.get::<_, i64>(1)?, r.get::<_, i64>(2)?)))?;
            for row in rows {
                match row {
                    Ok(x) => index.push(x),
                    Err(e) => {
                        log::warn!("{}: message index unreadable past {} rows: {e}", path.display(), index.len());
                        break;
                    }
                }
            }
        }
        Ok(SqliteFile { path: path.to_path_buf(), conn, topics, index, next: 0, stats: ReadStats::default() })
    }

    pub fn topics(&self) -> impl Iterator<Item = &SqliteTopic> {
        self.topics.values()
    }

    pub fn topic(&self, id: i64) -> Option<&SqliteTopic> {
        self.topics.get(&id)
    }

    /// Number of wanted messages in the file.
    pub fn len(&self) -> usize {
        self.index.len()
    }

    pub fn is_empty(&self) -> bool {
        self.index.is_empty()
    }

    /// Next message `(topic_id, timestamp, data)` in timestamp order.
    pub fn next_message(&mut self) -> Option<(i64, i64, Vec<u8>)> {
        while self.next < self.index.len() {
            let (ts, id, topic) = self.index[self.next];
            self.next += 1;
            let r = self
                .conn
                .prepare_cached("SELECT data FROM messages WHERE id = ?1")
                .and_then(|mut st| st.query_row([id], |r| r.get::<_, Vec<u8>>(0)));
            match r {
                Ok(data) => {
                    self.stats.messages += 1;
                    return Some((topic, ts, data));
                }
                Err(e) => {
                    self.stats.bad_records += 1;
                    log::warn!("{}: skipping unreadable message row {id}: {e}", self.path.display());
                }
            }
        }
        None
    }
}
