//! Per-cycle CSV logging off the control thread.
//!
//! The control thread only pushes fixed-size `Copy` records into a bounded channel
//! ([`CsvLog::try_log`], never blocks, never allocates); a writer thread formats and writes
//! them in batches (once a second at 1 kHz, more often when a faster loop needs it, so it
//! does not wake per cycle). If the writer falls behind the channel fills and records are
//! *dropped and counted* rather than delaying the loop; with the default capacity of
//! 65 536 records that takes over a minute of a stalled disk at 1 kHz.

use std::fs::File;
use std::io::{self, BufWriter, Write};
use std::path::{Path, PathBuf};
use std::thread::JoinHandle;
use std::time::Duration;

use crossbeam_channel::{Sender, TryRecvError, TrySendError};

/// Longest sleep of the writer thread between batches. Waking costs the writer more than
/// the rows it formats: a timer, two context switches, a `write` and the file system's
/// per-call bookkeeping, on cold caches. Per thread, over a 1 kHz run, the three writers
/// took 0.45 % of a core waking every 100 ms and 0.27 % waking every second
/// (`/proc/<pid>/task/<tid>/schedstat`). A process killed between two batches loses at
/// most this much of its log's tail.
const WRITER_INTERVAL_MAX: Duration = Duration::from_secs(1);

/// Shortest sleep between batches, reached only when a batch fills a quarter of the queue
/// at the longest (a fast lockstep run).
const WRITER_INTERVAL_MIN: Duration = Duration::from_millis(10);

/// The writer's next sleep after a batch of `batch` records from a queue of `capacity`:
/// halved while batches fill over a quarter of the queue, doubled (up to the longest)
/// while a batch twice as large would still fit in a quarter. A batch therefore never
/// comes near filling the queue at any loop rate (lockstep included), the rest of the
/// queue absorbs a stalled disk, and the writer wakes as rarely as that allows.
fn next_interval(interval: Duration, batch: usize, capacity: usize) -> Duration {
    if batch > capacity / 4 {
        (interval / 2).max(WRITER_INTERVAL_MIN)
    } else if batch <= capacity / 8 {
        (interval * 2).min(WRITER_INTERVAL_MAX)
    } else {
        interval
    }
}

/// A record type with a fixed CSV layout.
pub trait CsvRecord: Copy + Send + 'static {
    /// The header line, without the trailing newline.
    const HEADER: &'static str;
    /// Appends this record's fields (comma-separated, no newline) to `out`.
    fn write_row(&self, out: &mut String);
}

/// Counts of a finished log.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
pub struct CsvLogStats {
    /// Records written to the file.
    pub written: u64,
    /// Records dropped because the channel was full (or the writer had failed).
    pub dropped: u64,
}

/// Failure of a CSV log.
#[derive(Debug, thiserror::Error)]
pub enum CsvLogError {
    /// Creating the file or writing the header failed.
    #[error("cannot create CSV log {path}: {source}")]
    Create {
        /// The file.
        path: PathBuf,
        /// The I/O error.
        source: io::Error,
    },
    /// The writer thread could not be started.
    #[error("cannot start the CSV writer thread for {path}: {source}")]
    Spawn {
        /// The file.
        path: PathBuf,
        /// The I/O error.
        source: io::Error,
    },
    /// Writing a row or flushing failed; `written` rows made it to the file.
    #[error("writing CSV log {path} failed after {written} rows: {source}")]
    Write {
        /// The file.
        path: PathBuf,
        /// Rows written before the failure.
        written: u64,
        /// The I/O error.
        source: io::Error,
    },
    /// The writer thread panicked (a formatter bug).
    #[error("the CSV writer thread for {path} panicked")]
    WriterPanicked {
        /// The file.
        path: PathBuf,
    },
}

type WriterResult = Result<u64, (u64, io::Error)>;

/// A CSV file written by a background thread from records of type `T`.
pub struct CsvLog<T: Copy + Send + 'static> {
    tx: Option<Sender<T>>,
    writer: Option<JoinHandle<WriterResult>>,
    dropped: u64,
    path: PathBuf,
}

impl<T: Copy + Send + 'static> CsvLog<T> {
    /// Channel capacity that [`CsvLog::create`] callers should normally use.
    pub const DEFAULT_CAPACITY: usize = 1 << 16;

    /// Creates `path` (and its parent directories), writes `header` and a newline
    /// synchronously, so that a bad path fails at start-up, then starts the writer thread.
    /// `format` appends one record's fields (no newline) to the reused line buffer.
    pub fn create(
        path: impl AsRef<Path>,
        header: &str,
        format: fn(&T, &mut String),
        capacity: usize,
    ) -> Result<Self, CsvLogError> {
        let path = path.as_ref().to_path_buf();
        let create_err = |source| CsvLogError::Create {
            path: path.clone(),
            source,
        };
        if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
            std::fs::create_dir_all(dir).map_err(create_err)?;
        }
        let mut file = BufWriter::with_capacity(1 << 16, File::create(&path).map_err(create_err)?);
        file.write_all(header.as_bytes())
            .and_then(|()| file.write_all(b"\n"))
            .and_then(|()| file.flush())
            .map_err(create_err)?;

        let capacity = capacity.max(1);
        let (tx, rx) = crossbeam_channel::bounded::<T>(capacity);
        let thread_name = format!(
            "csv:{}",
            path.file_name()
                .map_or_else(String::new, |n| n.to_string_lossy().into_owned())
        );
        let writer = std::thread::Builder::new()
            .name(thread_name)
            .spawn(move || -> WriterResult {
                crate::affinity::pin_helper_thread();
                let mut line = String::with_capacity(1024);
                let mut written = 0u64;
                let mut interval = WRITER_INTERVAL_MIN;
                // Drain in batches on a timer instead of blocking on each record: a writer
                // woken per record costs the control loop a context switch every cycle
                // when it shares the core. Ends when every sender is gone, after draining.
                loop {
                    std::thread::park_timeout(interval);
                    let before = written;
                    loop {
                        match rx.try_recv() {
                            Ok(rec) => {
                                line.clear();
                                format(&rec, &mut line);
                                line.push('\n');
                                file.write_all(line.as_bytes()).map_err(|e| (written, e))?;
                                written += 1;
                            }
                            Err(TryRecvError::Empty) => {
                                // Flush each batch: if this process is killed, its file
                                // still has everything up to the last batch.
                                file.flush().map_err(|e| (written, e))?;
                                interval =
                                    next_interval(interval, (written - before) as usize, capacity);
                                break;
                            }
                            Err(TryRecvError::Disconnected) => {
                                file.flush().map_err(|e| (written, e))?;
                                return Ok(written);
                            }
                        }
                    }
                }
            })
            .map_err(|source| CsvLogError::Spawn {
                path: path.clone(),
                source,
            })?;

        Ok(Self {
            tx: Some(tx),
            writer: Some(writer),
            dropped: 0,
            path,
        })
    }

    /// Queues `rec` for writing. Never blocks: if the queue is full the record is dropped
    /// and counted. Returns whether it was queued.
    pub fn try_log(&mut self, rec: T) -> bool {
        let queued = match &self.tx {
            Some(tx) => match tx.try_send(rec) {
                Ok(()) => true,
                Err(TrySendError::Full(_) | TrySendError::Disconnected(_)) => false,
            },
            None => false,
        };
        if !queued {
            self.dropped += 1;
        }
        queued
    }

    /// Queues `rec`, waiting for room if the queue is full: for loops without a deadline
    /// (lockstep), where losing a row would be worse than waiting for the disk.
    pub fn log_blocking(&mut self, rec: T) -> bool {
        let queued = self.tx.as_ref().is_some_and(|tx| tx.send(rec).is_ok());
        if !queued {
            self.dropped += 1;
        }
        queued
    }

    /// Queues `rec` without waiting ([`try_log`](Self::try_log)) or waiting for room
    /// ([`log_blocking`](Self::log_blocking)).
    pub fn log(&mut self, rec: T, wait_for_room: bool) -> bool {
        if wait_for_room {
            self.log_blocking(rec)
        } else {
            self.try_log(rec)
        }
    }

    /// Records dropped so far.
    pub fn dropped(&self) -> u64 {
        self.dropped
    }

    /// The file being written.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Closes the queue, lets the writer drain it, flushes and joins it.
    pub fn finish(mut self) -> Result<CsvLogStats, CsvLogError> {
        self.tx = None;
        if let Some(w) = &self.writer {
            w.thread().unpark();
        }
        let Some(writer) = self.writer.take() else {
            return Err(CsvLogError::WriterPanicked {
                path: self.path.clone(),
            });
        };
        match writer.join() {
            Ok(Ok(written)) => Ok(CsvLogStats {
                written,
                dropped: self.dropped,
            }),
            Ok(Err((written, source))) => Err(CsvLogError::Write {
                path: self.path.clone(),
                written,
                source,
            }),
            Err(_) => Err(CsvLogError::WriterPanicked {
                path: self.path.clone(),
            }),
        }
    }
}

impl<T: Copy + Send + 'static> std::fmt::Debug for CsvLog<T> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("CsvLog")
            .field("path", &self.path)
            .field("dropped", &self.dropped)
            .field("open", &self.tx.is_some())
            .finish()
    }
}

impl<T: CsvRecord> CsvLog<T> {
    /// [`CsvLog::create`] with the record type's own header and formatter and the default
    /// capacity.
    pub fn for_record(path: impl AsRef<Path>) -> Result<Self, CsvLogError> {
        Self::create(path, T::HEADER, T::write_row, Self::DEFAULT_CAPACITY)
    }
}

impl<T: Copy + Send + 'static> Drop for CsvLog<T> {
    /// A log dropped without [`finish`](CsvLog::finish) (early return, panic) still drains
    /// and flushes what was queued.
    fn drop(&mut self) {
        self.tx = None;
        if let Some(writer) = self.writer.take() {
            writer.thread().unpark();
            let _ = writer.join();
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::fmt::Write as _;

    #[derive(Clone, Copy)]
    struct Row {
        seq: u64,
        value: f64,
    }

    impl CsvRecord for Row {
        const HEADER: &'static str = "seq,value";
        fn write_row(&self, out: &mut String) {
            let _ = write!(out, "{},{}", self.seq, self.value);
        }
    }

    fn temp_path(name: &str) -> PathBuf {
        std::env::temp_dir()
            .join(format!("arm-ipc-csv-test-{}", std::process::id()))
            .join(name)
    }

    /// Removes the file, and the test run's directory once the last test has emptied it.
    fn remove_temp(path: &std::path::Path) {
        let _ = std::fs::remove_file(path);
        if let Some(dir) = path.parent() {
            let _ = std::fs::remove_dir(dir);
        }
    }

    #[test]
    fn writes_header_then_every_record_in_order() {
        let path = temp_path("ordered.csv");
        let mut log = CsvLog::<Row>::for_record(&path).unwrap();
        for seq in 0..1000 {
            assert!(log.try_log(Row {
                seq,
                value: seq as f64 * 0.5
            }));
        }
        let stats = log.finish().unwrap();
        assert_eq!(
            stats,
            CsvLogStats {
                written: 1000,
                dropped: 0
            }
        );

        let text = std::fs::read_to_string(&path).unwrap();
        let lines: Vec<&str> = text.lines().collect();
        assert_eq!(lines.len(), 1001);
        assert_eq!(lines[0], "seq,value");
        assert_eq!(lines[1], "0,0");
        assert_eq!(lines[1000], "999,499.5");
        remove_temp(&path);
    }

    fn slow_format(r: &Row, out: &mut String) {
        std::thread::sleep(std::time::Duration::from_millis(2));
        let _ = write!(out, "{}", r.seq);
    }

    #[test]
    fn full_queue_drops_and_counts_instead_of_blocking() {
        let path = temp_path("slow.csv");
        let mut log = CsvLog::<Row>::create(&path, "seq", slow_format, 4).unwrap();
        for seq in 0..200 {
            log.try_log(Row { seq, value: 0.0 });
        }
        // 200 pushes into a 4-slot queue against a 2 ms/row writer: a blocking try_log
        // would have waited for room and dropped nothing.
        let stats = log.finish().unwrap();
        assert_eq!(stats.written + stats.dropped, 200);
        assert!(stats.dropped >= 100, "{stats:?}");
        let lines = std::fs::read_to_string(&path).unwrap().lines().count() as u64;
        assert_eq!(lines, 1 + stats.written);
        remove_temp(&path);
    }

    #[test]
    fn the_writer_wakes_once_a_second_at_1_khz_and_as_often_as_a_faster_loop_needs() {
        let settle = |rate_hz: f64, capacity: usize| {
            let mut i = WRITER_INTERVAL_MIN;
            for _ in 0..64 {
                let batch = (rate_hz * i.as_secs_f64()) as usize;
                i = next_interval(i, batch, capacity);
            }
            i
        };
        // The stage logs (8192 rows), the driver's (16384).
        assert_eq!(settle(1_000.0, 8192), WRITER_INTERVAL_MAX);
        assert_eq!(settle(1_000.0, 16384), WRITER_INTERVAL_MAX);
        for (rate, cap) in [
            (2e3, 8192),
            (1e4, 8192),
            (5e4, 8192),
            (1e5, 16384),
            (1e6, 8192),
        ] {
            let i = settle(rate, cap);
            let batch = rate * i.as_secs_f64();
            // Settled batches stay within a quarter of the queue (unless the shortest
            // interval cannot make them so: a million rows a second), and the interval
            // is as long as that allows.
            assert!(
                batch <= cap as f64 / 4.0 || i == WRITER_INTERVAL_MIN,
                "{rate} Hz, {cap}: {i:?}, {batch} rows"
            );
            assert!(
                batch > cap as f64 / 8.0 || i == WRITER_INTERVAL_MAX,
                "{rate} Hz: {i:?}"
            );
        }
        // An idle log sleeps the longest.
        assert_eq!(settle(0.0, 8192), WRITER_INTERVAL_MAX);
    }

    #[test]
    fn unwritable_path_fails_at_create() {
        let err = CsvLog::<Row>::for_record("/proc/definitely/not/here.csv").unwrap_err();
        assert!(matches!(err, CsvLogError::Create { .. }), "{err:?}");
    }

    #[test]
    fn dropping_without_finish_still_flushes() {
        let path = temp_path("dropped.csv");
        {
            let mut log = CsvLog::<Row>::for_record(&path).unwrap();
            log.try_log(Row { seq: 7, value: 1.0 });
        }
        assert_eq!(std::fs::read_to_string(&path).unwrap(), "seq,value\n7,1\n");
        remove_temp(&path);
    }
}
