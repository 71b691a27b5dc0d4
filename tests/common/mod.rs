//! Helpers shared by the integration tests.
#![allow(dead_code)] // each test binary uses a different subset

use std::io::{Read, Write};
use std::net::TcpStream;
use std::path::PathBuf;
use std::process::Child;
use std::time::Duration;

/// A child process killed (and reaped) when dropped, so a failing test leaves nothing running.
pub struct Process(pub Child);

impl Drop for Process {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

/// Runs `lcec ARGS` in `cwd` and waits for it to finish.
pub fn lcec(args: &[&str], cwd: &std::path::Path) -> std::process::Output {
    std::process::Command::new(env!("CARGO_BIN_EXE_lcec")).args(args).current_dir(cwd).output().expect("lcec runs")
}

/// Waits until something accepts connections on loopback `port`; panics
/// saying `what` did not start after `within`.
pub fn wait_for_port(port: u16, within: Duration, what: &str) {
    let deadline = std::time::Instant::now() + within;
    while TcpStream::connect(("127.0.0.1", port)).is_err() {
        assert!(std::time::Instant::now() < deadline, "{what} did not start");
        std::thread::sleep(Duration::from_millis(100));
    }
}

/// Waits for `lcec livox emulate`'s one line, "emulating … on 127.0.0.1:PORT, …",
/// which it prints once bound and sending, and returns PORT. The line is read on
/// a thread of its own that then drains the pipe, so a silent emulator cannot
/// hang the test; `Err` says why there is no port (the child needs `Stdio::piped`
/// stdout).
pub fn emulator_port(emulator: &mut Child, within: Duration) -> Result<u16, String> {
    use std::io::BufRead;
    let stdout = std::io::BufReader::new(emulator.stdout.take().ok_or("the emulator's stdout is not piped")?);
    let (line_tx, line_rx) = std::sync::mpsc::channel();
    std::thread::spawn(move || {
        for line in stdout.lines().map_while(Result::ok) {
            let _ = line_tx.send(line);
        }
    });
    let line = line_rx.recv_timeout(within).map_err(|why| match why {
        std::sync::mpsc::RecvTimeoutError::Timeout => format!("the emulator did not announce itself within {within:?}"),
        std::sync::mpsc::RecvTimeoutError::Disconnected => "the emulator exited without announcing itself".to_string(),
    })?;
    line.split_once(" on 127.0.0.1:")
        .and_then(|(_, rest)| rest.split(',').next()?.parse().ok())
        .ok_or_else(|| format!("no port in the emulator's announcement {line:?}"))
}

/// A loopback UDP port free at the time of asking.
pub fn free_udp_port() -> u16 {
    std::net::UdpSocket::bind("127.0.0.1:0").unwrap().local_addr().unwrap().port()
}

/// A loopback TCP port free at the time of asking.
pub fn free_tcp_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0").unwrap().local_addr().unwrap().port()
}

/// The shared data folder (`../shared` beside the checkout, as in CI), or
/// `$LCEC_SHARED`. Panics with instructions when neither exists: the real-data
/// tests must not pass by silently skipping.
pub fn shared_dir() -> PathBuf {
    if let Some(dir) = std::env::var_os("LCEC_SHARED") {
        return PathBuf::from(dir);
    }
    let manifest = PathBuf::from(env!("CARGO_MANIFEST_DIR"));
    let candidate = manifest.join("..").join("shared");
    assert!(
        candidate.join("data/real").is_dir(),
        "shared data not found at {} — check out the project beside `shared/` or set LCEC_SHARED",
        candidate.display()
    );
    candidate
}

/// `shared/data/real/<rel>`.
pub fn real(rel: &str) -> PathBuf {
    shared_dir().join("data/real").join(rel)
}

/// The `pts_in_image_with_ref_extrinsic` figure of a `FRAMES.txt` line,
/// selected by its source and frame columns.
pub fn expected_points_in_image(source: &str, frame: &str) -> usize {
    let text = std::fs::read_to_string(shared_dir().join("data/real/FRAMES.txt")).expect("FRAMES.txt readable");
    let line = text
        .lines()
        .find(|l| {
            let cols: Vec<&str> = l.split(" | ").collect();
            cols.len() > 2 && cols[0] == source && cols[1] == frame
        })
        .unwrap_or_else(|| panic!("FRAMES.txt has no line for {source} | {frame}"));
    let field = line
        .split(" | ")
        .find_map(|c| c.strip_prefix("pts_in_image_with_ref_extrinsic="))
        .expect("line has pts_in_image_with_ref_extrinsic");
    field.parse().expect("a count")
}

/// One HTTP/1.1 request with `Connection: close`; returns status and body.
pub fn http(
    port: u16,
    method: &str,
    path: &str,
    body: Option<&serde_json::Value>,
    headers: &[(&str, &str)],
) -> (u16, Vec<u8>) {
    let mut stream = TcpStream::connect(("127.0.0.1", port)).unwrap();
    stream.set_read_timeout(Some(Duration::from_secs(120))).unwrap();
    let payload = body.map(|b| b.to_string()).unwrap_or_default();
    let mut request = format!(
        "{method} {path} HTTP/1.1\r\nHost: 127.0.0.1\r\nConnection: close\r\nContent-Length: {}\r\n",
        payload.len()
    );
    if body.is_some() {
        request.push_str("Content-Type: application/json\r\n");
    }
    for (name, value) in headers {
        request.push_str(&format!("{name}: {value}\r\n"));
    }
    request.push_str("\r\n");
    request.push_str(&payload);
    stream.write_all(request.as_bytes()).unwrap();
    // chromedriver answers `Connection: close` but keeps the socket open: read by
    // Content-Length where there is one, to the end otherwise.
    let (mut response, mut buf) = (Vec::new(), [0u8; 65536]);
    let split = loop {
        if let Some(split) = response.windows(4).position(|w| w == b"\r\n\r\n") {
            break split;
        }
        let n = stream.read(&mut buf).unwrap();
        assert!(n > 0, "connection closed before the headers: {}", String::from_utf8_lossy(&response));
        response.extend_from_slice(&buf[..n]);
    };
    let head = String::from_utf8_lossy(&response[..split]).to_ascii_lowercase();
    let code = head.split(' ').nth(1).and_then(|c| c.parse().ok()).unwrap_or(0);
    let length =
        head.lines().find_map(|l| l.strip_prefix("content-length:")).and_then(|v| v.trim().parse::<usize>().ok());
    let mut body = response[split + 4..].to_vec();
    match length {
        Some(length) => {
            while body.len() < length {
                let n = stream.read(&mut buf).unwrap();
                assert!(n > 0, "connection closed inside the body");
                body.extend_from_slice(&buf[..n]);
            }
        }
        None => {
            stream.read_to_end(&mut body).unwrap();
        }
    }
    if head.contains("transfer-encoding: chunked") {
        body = dechunk(&body);
    }
    (code, body)
}

fn dechunk(mut data: &[u8]) -> Vec<u8> {
    let mut out = Vec::new();
    loop {
        let line_end = data.windows(2).position(|w| w == b"\r\n").unwrap();
        let size = usize::from_str_radix(String::from_utf8_lossy(&data[..line_end]).trim(), 16).unwrap();
        if size == 0 {
            return out;
        }
        out.extend_from_slice(&data[line_end + 2..line_end + 2 + size]);
        data = &data[line_end + 4 + size..];
    }
}
