//! Recording live traffic to pcap: the drivers offer every datagram they
//! receive from the LiDAR to a [`Tap`]; a writer thread appends them to a
//! classic nanosecond pcap ([`crate::capture::write_pcap`]'s format) that
//! `lcec livox info/decode` and every pcap tool read. The tap never blocks a
//! receive loop: when the writer falls behind (a slow disk), datagrams are
//! dropped from the recording and counted, never from the live stream.

use std::fs::File;
use std::io::{self, BufWriter, Write};
use std::net::SocketAddrV4;
use std::path::Path;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{mpsc, Arc};
use std::thread::JoinHandle;
use std::time::{SystemTime, UNIX_EPOCH};

use crate::capture::{append_pcap_record, pcap_header, Datagram};

/// Datagrams waiting for the writer.
const QUEUE: usize = 8192;

/// The receive loops' end of a recording.
#[derive(Debug, Clone)]
pub struct Tap {
    queue: mpsc::SyncSender<Datagram>,
    dropped: Arc<AtomicU64>,
}

impl Tap {
    /// Offers a datagram received from `from` on the local address `to`, stamped now.
    pub fn offer(&self, from: SocketAddrV4, to: SocketAddrV4, payload: &[u8]) {
        let datagram = Datagram {
            capture_ns: SystemTime::now().duration_since(UNIX_EPOCH).unwrap_or_default().as_nanos() as u64,
            source: (from.ip().octets(), from.port()),
            destination: (to.ip().octets(), to.port()),
            payload: payload.to_vec(),
        };
        if self.queue.try_send(datagram).is_err() {
            self.dropped.fetch_add(1, Ordering::Relaxed);
        }
    }

    /// Datagrams left out of the recording because the writer fell behind.
    pub fn dropped(&self) -> u64 {
        self.dropped.load(Ordering::Relaxed)
    }
}

/// Creates `path` and starts the writer; the recording ends (flushed) when every
/// [`Tap`] clone is dropped, and the handle returns the datagrams written.
pub fn record_pcap(path: &Path) -> io::Result<(Tap, JoinHandle<io::Result<u64>>)> {
    let mut file = BufWriter::new(File::create(path)?);
    file.write_all(&pcap_header())?;
    let (queue, datagrams) = mpsc::sync_channel::<Datagram>(QUEUE);
    let writer = std::thread::Builder::new().name("livox pcap writer".into()).spawn(move || {
        let (mut written, mut record) = (0u64, Vec::new());
        for datagram in datagrams {
            record.clear();
            append_pcap_record(&datagram, &mut record);
            file.write_all(&record)?;
            written += 1;
        }
        file.flush()?;
        file.into_inner().map_err(|e| e.into_error())?.sync_all()?;
        Ok(written)
    })?;
    Ok((Tap { queue, dropped: Arc::default() }, writer))
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::net::Ipv4Addr;

    #[test]
    fn a_recording_reads_back_as_a_capture() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("live.pcap");
        let (tap, writer) = record_pcap(&path).unwrap();
        let (from, to) =
            (SocketAddrV4::new(Ipv4Addr::new(192, 168, 1, 100), 65000), SocketAddrV4::new(Ipv4Addr::LOCALHOST, 56001));
        for i in 0..5u8 {
            tap.offer(from, to, &[i; 30]);
        }
        drop(tap);
        assert_eq!(writer.join().unwrap().unwrap(), 5);
        let (datagrams, stats) = crate::capture::read_capture(&std::fs::read(&path).unwrap()).unwrap();
        assert_eq!(stats.udp, 5);
        assert_eq!(datagrams[4].payload, vec![4; 30]);
        assert_eq!(
            (datagrams[0].source, datagrams[0].destination),
            (([192, 168, 1, 100], 65000), ([127, 0, 0, 1], 56001))
        );
        assert!(datagrams.windows(2).all(|w| w[0].capture_ns <= w[1].capture_ns));
    }
}
