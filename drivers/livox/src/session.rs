//! The SDK1 device session as a sans-IO state machine (quinn-proto style):
//! datagrams and time go in, datagrams to send and events come out. The async
//! layer owns the sockets and the timer and only shuttles bytes, so every
//! behaviour — discovery, handshake, heartbeat, loss, reconnect — is tested
//! here with a fake clock (LIVOX.md A.2).

use crate::sdk1::{decode_frame, Command, FrameKind, HeartbeatAck};
use std::collections::VecDeque;
use std::time::{Duration, Instant};

/// The LiDAR's command port (A.2).
pub const LIDAR_COMMAND_PORT: u16 = 65000;

/// Which LiDAR to connect to.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum LidarSelector {
    /// The 16-byte broadcast code (serial) as the LiDAR broadcasts it; only
    /// the bytes up to the first NUL are compared.
    BroadcastCode([u8; 16]),
    /// The LiDAR's IPv4 address.
    Ip([u8; 4]),
}

/// Session parameters; defaults are the SDK's (A.2).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct SessionConfig {
    pub lidar: LidarSelector,
    /// The host address the LiDAR should send to.
    pub host_ip: [u8; 4],
    pub data_port: u16,
    pub cmd_port: u16,
    pub imu_port: u16,
    /// The LiDAR's command port (65000 on real sensors; configurable for the emulator).
    pub lidar_cmd_port: u16,
    /// Heartbeat period (SDK: 800 ms; the protocol requires ≥ 1 Hz).
    pub heartbeat_interval: Duration,
    /// A handshake or start command unanswered this long is retried from discovery (SDK: 500 ms).
    pub ack_timeout: Duration,
    /// No heartbeat ACK for this long means the LiDAR is lost (SDK: 3 s).
    pub loss_timeout: Duration,
    /// No point data for this long while streaming means the LiDAR is silent.
    pub data_timeout: Duration,
}

impl SessionConfig {
    pub fn new(lidar: LidarSelector, host_ip: [u8; 4]) -> Self {
        Self {
            lidar,
            host_ip,
            data_port: 56001,
            cmd_port: 55501,
            imu_port: 56001,
            lidar_cmd_port: LIDAR_COMMAND_PORT,
            heartbeat_interval: Duration::from_millis(800),
            ack_timeout: Duration::from_millis(500),
            loss_timeout: Duration::from_secs(3),
            data_timeout: Duration::from_secs(1),
        }
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SessionState {
    /// Waiting for the LiDAR's broadcast.
    Discovering,
    /// Handshake sent, waiting for its ACK.
    Handshaking,
    /// Start-sampling sent, waiting for its ACK.
    Starting,
    /// Sampling, with point data arriving.
    Streaming,
    /// Sampling acknowledged but no point data for `data_timeout`.
    Silent,
}

/// Something the owner should know about.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum SessionEvent {
    Discovered {
        ip: [u8; 4],
        device_type: u8,
    },
    Connected,
    Heartbeat(HeartbeatAck),
    /// The LiDAR acknowledged a command with a non-zero return code.
    Refused {
        cmd_set: u8,
        cmd_id: u8,
        ret_code: u8,
    },
    DataSilent,
    DataResumed,
    /// Connection lost; discovery restarts.
    Lost {
        reason: &'static str,
    },
}

/// A datagram to send.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Transmit {
    pub destination: ([u8; 4], u16),
    pub payload: Vec<u8>,
}

/// The session state machine.
#[derive(Debug)]
pub struct Session {
    config: SessionConfig,
    state: SessionState,
    lidar_ip: Option<[u8; 4]>,
    seq: u16,
    /// When the pending handshake/start was sent.
    pending_since: Option<Instant>,
    next_heartbeat: Option<Instant>,
    last_ack: Option<Instant>,
    last_data: Option<Instant>,
    transmits: VecDeque<Transmit>,
    events: VecDeque<SessionEvent>,
}

impl Session {
    pub fn new(config: SessionConfig) -> Self {
        Self {
            config,
            state: SessionState::Discovering,
            lidar_ip: None,
            seq: 0,
            pending_since: None,
            next_heartbeat: None,
            last_ack: None,
            last_data: None,
            transmits: VecDeque::new(),
            events: VecDeque::new(),
        }
    }

    pub fn state(&self) -> SessionState {
        self.state
    }

    /// The connected LiDAR's IP.
    pub fn lidar_ip(&self) -> Option<[u8; 4]> {
        self.lidar_ip
    }

    fn send(&mut self, command: Command) {
        let Some(ip) = self.lidar_ip else { return };
        // The SDK wraps 65535 → 1.
        self.seq = if self.seq == u16::MAX { 1 } else { self.seq + 1 };
        let mut payload = Vec::new();
        command.encode(self.seq, &mut payload);
        self.transmits.push_back(Transmit { destination: (ip, self.config.lidar_cmd_port), payload });
    }

    fn matches(&self, ip: [u8; 4], code: &[u8; 16]) -> bool {
        match self.config.lidar {
            LidarSelector::Ip(wanted) => wanted == ip,
            LidarSelector::BroadcastCode(wanted) => {
                let trim = |c: &[u8; 16]| c.iter().position(|&b| b == 0).map_or(16, |n| n);
                wanted[..trim(&wanted)] == code[..trim(code)]
            }
        }
    }

    /// Feeds a datagram received on the broadcast port (55000) or the host
    /// command port. Malformed datagrams are ignored (the owner counts them).
    pub fn handle_datagram(&mut self, now: Instant, from: ([u8; 4], u16), bytes: &[u8]) {
        let Ok(frame) = decode_frame(bytes) else { return };
        match (frame.kind, frame.cmd_set, frame.cmd_id) {
            (FrameKind::Message, 0, 0x00) if self.state == SessionState::Discovering => {
                let Ok(Command::Broadcast { broadcast_code, device_type }) = Command::parse(&frame) else { return };
                if !self.matches(from.0, &broadcast_code) {
                    return;
                }
                self.lidar_ip = Some(from.0);
                self.events.push_back(SessionEvent::Discovered { ip: from.0, device_type });
                let c = self.config;
                self.send(Command::Handshake {
                    host_ip: c.host_ip,
                    data_port: c.data_port,
                    cmd_port: c.cmd_port,
                    imu_port: c.imu_port,
                });
                self.state = SessionState::Handshaking;
                self.pending_since = Some(now);
            }
            (FrameKind::Ack, set, id) if Some(from.0) == self.lidar_ip => {
                let ret_code = frame.data.first().copied().unwrap_or(0xFF);
                if ret_code != 0 {
                    self.events.push_back(SessionEvent::Refused { cmd_set: set, cmd_id: id, ret_code });
                }
                match (set, id) {
                    (0, 0x01) if self.state == SessionState::Handshaking && ret_code == 0 => {
                        self.last_ack = Some(now);
                        self.next_heartbeat = Some(now + self.config.heartbeat_interval);
                        self.send(Command::Sampling(true));
                        self.state = SessionState::Starting;
                        self.pending_since = Some(now);
                    }
                    (0, 0x04) if self.state == SessionState::Starting && ret_code == 0 => {
                        self.state = SessionState::Streaming;
                        self.pending_since = None;
                        self.last_data = Some(now);
                        self.events.push_back(SessionEvent::Connected);
                    }
                    (0, 0x03) => {
                        self.last_ack = Some(now);
                        if let Ok(ack) = HeartbeatAck::parse(frame.data) {
                            self.events.push_back(SessionEvent::Heartbeat(ack));
                        }
                    }
                    _ => {}
                }
            }
            _ => {}
        }
    }

    /// Notes that point data from the LiDAR arrived.
    pub fn handle_data(&mut self, now: Instant) {
        self.last_data = Some(now);
        if self.state == SessionState::Silent {
            self.state = SessionState::Streaming;
            self.events.push_back(SessionEvent::DataResumed);
        }
    }

    /// When [`Session::handle_timeout`] must next be called.
    pub fn poll_timeout(&self) -> Option<Instant> {
        let pending = self.pending_since.map(|t| t + self.config.ack_timeout);
        let loss = self.last_ack.filter(|_| self.connected()).map(|t| t + self.config.loss_timeout);
        let silence =
            self.last_data.filter(|_| self.state == SessionState::Streaming).map(|t| t + self.config.data_timeout);
        [pending, self.next_heartbeat, loss, silence].into_iter().flatten().min()
    }

    fn connected(&self) -> bool {
        matches!(self.state, SessionState::Starting | SessionState::Streaming | SessionState::Silent)
    }

    /// Advances time: retries, heartbeats, loss and silence detection.
    pub fn handle_timeout(&mut self, now: Instant) {
        if let Some(since) = self.pending_since {
            if now >= since + self.config.ack_timeout
                && matches!(self.state, SessionState::Handshaking | SessionState::Starting)
            {
                self.reset("the LiDAR did not acknowledge the handshake or start command");
                return;
            }
        }
        if self.connected() {
            if self.last_ack.is_some_and(|t| now >= t + self.config.loss_timeout) {
                self.reset("no heartbeat acknowledgement within the loss timeout");
                return;
            }
            if let Some(due) = self.next_heartbeat {
                if now >= due {
                    self.send(Command::Heartbeat);
                    self.next_heartbeat = Some(now + self.config.heartbeat_interval);
                }
            }
        }
        if self.state == SessionState::Streaming && self.last_data.is_some_and(|t| now >= t + self.config.data_timeout)
        {
            self.state = SessionState::Silent;
            self.events.push_back(SessionEvent::DataSilent);
        }
    }

    fn reset(&mut self, reason: &'static str) {
        self.state = SessionState::Discovering;
        self.pending_since = None;
        self.next_heartbeat = None;
        self.last_ack = None;
        self.last_data = None;
        self.events.push_back(SessionEvent::Lost { reason });
    }

    /// Stops sampling and disconnects (the owner sends the queued datagrams).
    pub fn close(&mut self) {
        if self.connected() {
            self.send(Command::Sampling(false));
            self.send(Command::Disconnect);
        }
        self.state = SessionState::Discovering;
        self.pending_since = None;
        self.next_heartbeat = None;
        self.last_ack = None;
    }

    pub fn poll_transmit(&mut self) -> Option<Transmit> {
        self.transmits.pop_front()
    }

    pub fn poll_event(&mut self) -> Option<SessionEvent> {
        self.events.pop_front()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::sdk1::{encode_frame, Frame};

    const LIDAR: [u8; 4] = [192, 168, 1, 3];
    const CODE: [u8; 16] = *b"3GGDJ6K00100191\0";

    fn broadcast() -> Vec<u8> {
        let mut out = Vec::new();
        Command::Broadcast { broadcast_code: CODE, device_type: 6 }.encode(0, &mut out);
        out
    }

    fn ack(seq: u16, cmd_id: u8, data: &[u8]) -> Vec<u8> {
        let mut out = Vec::new();
        encode_frame(&Frame { kind: FrameKind::Ack, seq, cmd_set: 0, cmd_id, data }, &mut out);
        out
    }

    fn sent(session: &mut Session) -> Vec<Command> {
        std::iter::from_fn(|| session.poll_transmit())
            .map(|t| {
                assert_eq!(t.destination, (LIDAR, LIDAR_COMMAND_PORT));
                Command::parse(&decode_frame(&t.payload).unwrap()).unwrap()
            })
            .collect()
    }

    fn connect(session: &mut Session, now: Instant) {
        session.handle_datagram(now, (LIDAR, 65000), &broadcast());
        assert!(matches!(
            sent(session)[..],
            [Command::Handshake { host_ip: [192, 168, 1, 50], data_port: 56001, cmd_port: 55501, imu_port: 56001 }]
        ));
        session.handle_datagram(now, (LIDAR, 65000), &ack(1, 0x01, &[0]));
        assert_eq!(sent(session), vec![Command::Sampling(true)]);
        session.handle_datagram(now, (LIDAR, 65000), &ack(2, 0x04, &[0]));
        assert_eq!(session.state(), SessionState::Streaming);
    }

    fn session() -> Session {
        Session::new(SessionConfig::new(LidarSelector::BroadcastCode(CODE), [192, 168, 1, 50]))
    }

    #[test]
    fn discovers_handshakes_and_starts_sampling() {
        let t0 = Instant::now();
        let mut s = session();
        connect(&mut s, t0);
        let events: Vec<_> = std::iter::from_fn(|| s.poll_event()).collect();
        assert_eq!(events, vec![SessionEvent::Discovered { ip: LIDAR, device_type: 6 }, SessionEvent::Connected]);
    }

    #[test]
    fn ignores_other_lidars_and_garbage() {
        let t0 = Instant::now();
        let mut s = Session::new(SessionConfig::new(LidarSelector::Ip([10, 0, 0, 9]), [10, 0, 0, 1]));
        s.handle_datagram(t0, (LIDAR, 65000), &broadcast());
        s.handle_datagram(t0, (LIDAR, 65000), b"\xAA\x01garbage");
        assert_eq!((s.state(), s.poll_transmit()), (SessionState::Discovering, None));
    }

    #[test]
    fn heartbeats_every_800_ms_and_detects_loss_after_3_s() {
        let t0 = Instant::now();
        let mut s = session();
        connect(&mut s, t0);
        let ms = |n: u64| t0 + Duration::from_millis(n);
        // Data keeps flowing; heartbeats go out on schedule and are acknowledged at first.
        let mut heartbeats = 0;
        for step in 1..=10 {
            let now = ms(step * 400);
            s.handle_data(now);
            s.handle_timeout(now);
            heartbeats += sent(&mut s).iter().filter(|c| **c == Command::Heartbeat).count();
            if step <= 4 {
                s.handle_datagram(
                    now,
                    (LIDAR, 65000),
                    &ack(9, 0x03, &HeartbeatAck { ret_code: 0, work_state: 1, feature: 0, status: 0 }.payload()),
                );
            }
        }
        assert_eq!(heartbeats, 5, "one per 800 ms over 4 s");
        assert_eq!(s.state(), SessionState::Streaming);
        // Last ACK at 1.6 s: lost at 4.6 s.
        assert!(s.poll_timeout().unwrap() <= ms(4_600));
        s.handle_timeout(ms(4_600));
        assert_eq!(s.state(), SessionState::Discovering);
        assert!(std::iter::from_fn(|| s.poll_event()).any(|e| matches!(e, SessionEvent::Lost { .. })));
        // The next broadcast reconnects.
        connect(&mut s, ms(5_000));
    }

    #[test]
    fn reports_silence_and_resumption() {
        let t0 = Instant::now();
        let mut s = session();
        connect(&mut s, t0);
        while s.poll_event().is_some() {}
        s.handle_timeout(t0 + Duration::from_millis(1_000));
        assert_eq!(s.state(), SessionState::Silent);
        s.handle_data(t0 + Duration::from_millis(1_100));
        assert_eq!(s.state(), SessionState::Streaming);
        let events: Vec<_> = std::iter::from_fn(|| s.poll_event()).collect();
        assert_eq!(events, vec![SessionEvent::DataSilent, SessionEvent::DataResumed]);
    }

    #[test]
    fn retries_an_unanswered_handshake_and_reports_refusals() {
        let t0 = Instant::now();
        let mut s = session();
        s.handle_datagram(t0, (LIDAR, 65000), &broadcast());
        sent(&mut s);
        s.handle_timeout(t0 + Duration::from_millis(500));
        assert_eq!(s.state(), SessionState::Discovering);
        s.handle_datagram(t0, (LIDAR, 65000), &broadcast());
        s.handle_datagram(t0, (LIDAR, 65000), &ack(3, 0x01, &[1]));
        assert_eq!(s.state(), SessionState::Handshaking, "a refused handshake does not proceed");
        assert!(std::iter::from_fn(|| s.poll_event())
            .any(|e| e == SessionEvent::Refused { cmd_set: 0, cmd_id: 1, ret_code: 1 }));
    }

    #[test]
    fn close_stops_sampling_and_disconnects() {
        let t0 = Instant::now();
        let mut s = session();
        connect(&mut s, t0);
        s.close();
        assert_eq!(sent(&mut s), vec![Command::Sampling(false), Command::Disconnect]);
    }
}
