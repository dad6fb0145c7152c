//! Helpers for Huginn's tests: where the shared test media is, and running Huginn's
//! binaries as real processes.
//!
//! The binaries come from the same target folder as the test itself; the test command in
//! README.md builds them first (`cargo build --workspace --bins`).

use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

/// The repository's root folder.
pub fn repo_root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("..")
}

/// A file of `../shared/media` (or `$HUGINN_SHARED/media`), the real footage tests read.
pub fn shared_media(name: &str) -> PathBuf {
    let root = std::env::var_os("HUGINN_SHARED")
        .map(PathBuf::from)
        .unwrap_or_else(|| repo_root().join("../shared"));
    let path = root.join("media").join(name);
    assert!(
        path.exists(),
        "{} is missing: the tests need ../shared beside the repository (or HUGINN_SHARED)",
        path.display()
    );
    path
}

/// Path of a workspace binary built next to this test executable.
pub fn binary(name: &str) -> PathBuf {
    let exe = std::env::current_exe().expect("test executable path");
    // target/<profile>/deps/<test> → target/<profile>/<name>
    let dir = exe.parent().and_then(|d| d.parent()).expect("target folder");
    let path = dir.join(name);
    assert!(
        path.exists(),
        "{} is not built: run `cargo build --workspace --bins` before the tests",
        path.display()
    );
    path
}

/// A child process that is killed when the test ends, pass or fail.
pub struct Running {
    pub child: Child,
    pub first_line: String,
}

impl Drop for Running {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

impl Running {
    /// Sends SIGTERM and waits up to `timeout` for the process to exit.
    pub fn terminate(&mut self, timeout: Duration) -> Option<std::process::ExitStatus> {
        let _ = Command::new("kill")
            .arg("-TERM")
            .arg(self.child.id().to_string())
            .status();
        let deadline = Instant::now() + timeout;
        while Instant::now() < deadline {
            if let Ok(Some(status)) = self.child.try_wait() {
                return Some(status);
            }
            std::thread::sleep(Duration::from_millis(20));
        }
        None
    }
}

/// Starts `command` and waits for its first line on stdout (how the services announce
/// the address they bound).
pub fn start(mut command: Command) -> Running {
    let mut child = command
        .stdout(Stdio::piped())
        .stderr(Stdio::inherit())
        .spawn()
        .expect("start process");
    let stdout = child.stdout.take().expect("piped stdout");
    let (tx, rx) = std::sync::mpsc::channel();
    std::thread::spawn(move || {
        let mut line = String::new();
        let _ = BufReader::new(stdout).read_line(&mut line);
        let _ = tx.send(line);
    });
    let first_line = rx.recv_timeout(Duration::from_secs(20)).unwrap_or_default();
    Running { child, first_line }
}

/// A free TCP port on 127.0.0.1 (bound, then released for the caller to use).
pub fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0")
        .and_then(|l| l.local_addr())
        .map(|a| a.port())
        .expect("a free port on 127.0.0.1")
}

/// A port on 127.0.0.1 where nothing listens for as long as this lives: bound but never
/// listening, so a connection to it is refused, and no other process or test can take it.
/// A port from [`free_port`] is only free when asked: a server another test starts in the
/// meantime may be given it, and a test of "nothing listens there" would then reach it.
pub struct ClosedPort {
    pub port: u16,
    _socket: socket2::Socket,
}

impl ClosedPort {
    pub fn reserve() -> ClosedPort {
        let socket = socket2::Socket::new(socket2::Domain::IPV4, socket2::Type::STREAM, None).expect("a TCP socket");
        let any_port = std::net::SocketAddr::from(([127, 0, 0, 1], 0));
        socket.bind(&any_port.into()).expect("a port on 127.0.0.1");
        let port = socket
            .local_addr()
            .ok()
            .and_then(|a| a.as_socket())
            .map(|a| a.port())
            .expect("the bound port");
        ClosedPort { port, _socket: socket }
    }
}

/// A private Redis server on a free port, stopped when dropped: tests that flush or restart
/// Redis cannot disturb each other or the machine's own Redis.
pub struct RedisServer {
    pub port: u16,
    child: Option<Child>,
    dir: PathBuf,
}

impl RedisServer {
    pub fn start() -> Self {
        let port = free_port();
        let dir = std::env::temp_dir().join(format!("huginn-redis-{}-{port}", std::process::id()));
        std::fs::create_dir_all(&dir).expect("scratch folder for Redis");
        let mut server = RedisServer { port, child: None, dir };
        server.restart();
        server
    }

    pub fn url(&self) -> String {
        format!("redis://127.0.0.1:{}", self.port)
    }

    /// The server's process id, while it runs.
    pub fn pid(&self) -> Option<u32> {
        self.child.as_ref().map(Child::id)
    }

    /// Stops the server (every key is lost: it keeps nothing on disk).
    pub fn kill(&mut self) {
        if let Some(mut child) = self.child.take() {
            let _ = child.kill();
            let _ = child.wait();
        }
    }

    /// Starts it again on the same port, empty.
    pub fn restart(&mut self) {
        self.kill();
        let child = Command::new("redis-server")
            .args([
                "--port",
                &self.port.to_string(),
                "--bind",
                "127.0.0.1",
                "--save",
                "",
                "--appendonly",
                "no",
            ])
            .arg("--dir")
            .arg(&self.dir)
            .stdout(Stdio::null())
            .stderr(Stdio::inherit())
            .spawn()
            .expect("redis-server on PATH (scripts/install.sh installs it)");
        self.child = Some(child);
        let deadline = Instant::now() + Duration::from_secs(10);
        while std::net::TcpStream::connect(("127.0.0.1", self.port)).is_err() {
            assert!(
                Instant::now() < deadline,
                "redis-server did not start on port {}",
                self.port
            );
            std::thread::sleep(Duration::from_millis(20));
        }
    }

    /// Runs one redis-cli command against this server and returns its output.
    pub fn cli(&self, args: &[&str]) -> String {
        let out = Command::new("redis-cli")
            .args(["-p", &self.port.to_string()])
            .args(args)
            .output()
            .expect("redis-cli on PATH");
        String::from_utf8_lossy(&out.stdout).trim().to_owned()
    }
}

impl Drop for RedisServer {
    fn drop(&mut self) {
        self.kill();
        let _ = std::fs::remove_dir_all(&self.dir);
    }
}

/// The Postgres server the tests use: 127.0.0.1:5432, or `HUGINN_TEST_POSTGRES`.
pub fn postgres_server() -> String {
    std::env::var("HUGINN_TEST_POSTGRES").unwrap_or_else(|_| "postgres://postgres@127.0.0.1:5432".into())
}

/// A fresh, empty Postgres database, dropped (with its connections) when the value is.
pub struct PostgresDatabase {
    pub name: String,
}

impl PostgresDatabase {
    pub fn create(label: &str) -> Self {
        use std::sync::atomic::{AtomicU32, Ordering};
        static N: AtomicU32 = AtomicU32::new(0);
        let name = format!(
            "huginn_{label}_{}_{}",
            std::process::id(),
            N.fetch_add(1, Ordering::SeqCst)
        );
        psql(&format!("CREATE DATABASE {name}"));
        PostgresDatabase { name }
    }

    pub fn url(&self) -> String {
        format!("{}/{}", postgres_server(), self.name)
    }

    /// Runs SQL in this database and returns psql's unaligned, tuples-only output.
    pub fn query(&self, sql: &str) -> String {
        psql_in(&self.url(), sql)
    }
}

impl Drop for PostgresDatabase {
    fn drop(&mut self) {
        let _ = Command::new("psql")
            .args([&format!("{}/postgres", postgres_server()), "-qAtc"])
            .arg(format!("DROP DATABASE IF EXISTS {} WITH (FORCE)", self.name))
            .output();
    }
}

fn psql(sql: &str) -> String {
    psql_in(&format!("{}/postgres", postgres_server()), sql)
}

fn psql_in(url: &str, sql: &str) -> String {
    let out = Command::new("psql")
        .args([url, "-qAt", "-v", "ON_ERROR_STOP=1", "-c", sql])
        .output()
        .expect("psql on PATH (scripts/install.sh installs it)");
    assert!(
        out.status.success(),
        "psql {sql:?} failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8_lossy(&out.stdout).trim().to_owned()
}

/// Starts `huginn-coordinator` on an ephemeral port of 127.0.0.1 against `database_url` and
/// `redis_url`, with `extra` flags; returns the process and its `http://` address.
pub fn start_coordinator(database_url: &str, redis_url: &str, extra: &[&str]) -> (Running, String) {
    let mut cmd = Command::new(binary("huginn-coordinator"));
    cmd.args([
        "--listen",
        "127.0.0.1:0",
        "--database-url",
        database_url,
        "--redis-url",
        redis_url,
    ])
    .args(extra)
    .env(
        "HUGINN_LOG",
        std::env::var("HUGINN_TEST_LOG").unwrap_or_else(|_| "warn".into()),
    );
    let running = start(cmd);
    let addr = running
        .first_line
        .trim()
        .strip_prefix("huginn-coordinator listening on ")
        .unwrap_or_else(|| panic!("unexpected first line {:?}", running.first_line))
        .to_owned();
    (running, format!("http://{addr}"))
}

/// CPU seconds (user + system) a process has used so far, from /proc; 0 where unknown.
pub fn cpu_seconds(pid: u32) -> f64 {
    let Ok(stat) = std::fs::read_to_string(format!("/proc/{pid}/stat")) else {
        return 0.0;
    };
    // Fields after the command name (which may hold spaces) start after the last ')'.
    let fields: Vec<&str> = stat.rsplit(')').next().unwrap_or_default().split_whitespace().collect();
    let ticks: f64 = fields
        .get(11..13)
        .map_or(0.0, |f| f.iter().filter_map(|v| v.parse::<f64>().ok()).sum());
    ticks / 100.0
}

/// A TCP relay on 127.0.0.1 that holds every chunk of bytes for `one_way` before passing it
/// on, in either direction: a server across a network, for benchmarks on one machine (this
/// one has no `tc netem`). Threads, not timers, because tokio's timers tick in whole
/// milliseconds and a network's round trips are fractions of one. Runs until the process ends.
pub struct DelayProxy {
    pub port: u16,
}

impl DelayProxy {
    pub fn start(upstream: &str, one_way: Duration) -> Self {
        let listener = std::net::TcpListener::bind("127.0.0.1:0").expect("a port for the delay proxy");
        let port = listener.local_addr().expect("its address").port();
        let upstream = upstream.to_owned();
        std::thread::spawn(move || {
            for client in listener.incoming() {
                let Ok(client) = client else { continue };
                let Ok(server) = std::net::TcpStream::connect(&upstream) else {
                    continue;
                };
                let _ = (client.set_nodelay(true), server.set_nodelay(true));
                if let (Ok(c), Ok(s)) = (client.try_clone(), server.try_clone()) {
                    delayed_relay(c, s, one_way);
                    delayed_relay(server, client, one_way);
                }
            }
        });
        Self { port }
    }
}

/// Copies `from` to `to`, each chunk `delay` after it was read, in order.
fn delayed_relay(mut from: std::net::TcpStream, mut to: std::net::TcpStream, delay: Duration) {
    use std::io::{Read, Write};
    let (tx, rx) = std::sync::mpsc::channel::<(std::time::Instant, Vec<u8>)>();
    std::thread::spawn(move || {
        let mut buf = vec![0u8; 64 * 1024];
        while let Ok(n @ 1..) = from.read(&mut buf) {
            if tx.send((std::time::Instant::now() + delay, buf[..n].to_vec())).is_err() {
                break;
            }
        }
    });
    std::thread::spawn(move || {
        for (due, bytes) in rx {
            let now = std::time::Instant::now();
            if due > now {
                std::thread::sleep(due - now);
            }
            if to.write_all(&bytes).is_err() {
                break;
            }
        }
        let _ = to.shutdown(std::net::Shutdown::Write);
    });
}

/// Seconds the whole machine's cores have spent busy and idle (I/O wait counts as idle), from
/// the first line of /proc/stat; zeros where unknown. Busy includes the kernel's interrupt
/// work, which no process's own figures show.
pub fn machine_cpu_seconds() -> (f64, f64) {
    let stat = std::fs::read_to_string("/proc/stat").unwrap_or_default();
    let ticks: Vec<f64> = stat
        .lines()
        .next()
        .unwrap_or_default()
        .split_whitespace()
        .skip(1)
        .take(8)
        .filter_map(|v| v.parse().ok())
        .collect();
    if ticks.len() < 8 {
        return (0.0, 0.0);
    }
    let idle = ticks[3] + ticks[4];
    let busy: f64 = ticks.iter().sum::<f64>() - idle;
    (busy / 100.0, idle / 100.0)
}

/// Peak resident memory (VmHWM) of a process so far, in MiB, from /proc; 0 where unknown.
pub fn peak_rss_mib(pid: u32) -> f64 {
    std::fs::read_to_string(format!("/proc/{pid}/status"))
        .ok()
        .and_then(|s| {
            s.lines()
                .find(|l| l.starts_with("VmHWM:"))
                .and_then(|l| l.split_whitespace().nth(1).and_then(|v| v.parse::<f64>().ok()))
        })
        .unwrap_or(0.0)
        / 1024.0
}

/// CPU seconds used so far by every process whose command name is `name`.
pub fn cpu_seconds_of(name: &str) -> f64 {
    let Ok(dir) = std::fs::read_dir("/proc") else {
        return 0.0;
    };
    dir.filter_map(|e| e.ok()?.file_name().to_str()?.parse::<u32>().ok())
        .filter(|pid| std::fs::read_to_string(format!("/proc/{pid}/comm")).is_ok_and(|c| c.trim() == name))
        .map(cpu_seconds)
        .sum()
}

/// A private Postgres server (its own data folder and port), for tests that stop and start
/// the database under a running cluster. Run as the `postgres` user when the tests run as
/// root, since Postgres refuses to run as root.
pub struct PrivatePostgres {
    pub port: u16,
    dir: PathBuf,
}

impl PrivatePostgres {
    fn bin(name: &str) -> PathBuf {
        let root = PathBuf::from("/usr/lib/postgresql");
        let mut versions: Vec<PathBuf> = std::fs::read_dir(&root)
            .map(|d| d.filter_map(|e| e.ok().map(|e| e.path())).collect())
            .unwrap_or_default();
        versions.sort();
        versions
            .last()
            .map(|v| v.join("bin").join(name))
            .unwrap_or_else(|| PathBuf::from(name))
    }

    fn as_owner(program: &Path) -> Command {
        let is_root = Command::new("id")
            .arg("-u")
            .output()
            .map(|o| String::from_utf8_lossy(&o.stdout).trim() == "0")
            .unwrap_or(false);
        if is_root {
            let mut c = Command::new("runuser");
            c.args(["-u", "postgres", "--"]).arg(program);
            c
        } else {
            Command::new(program)
        }
    }

    pub fn start() -> Self {
        let port = free_port();
        let dir = std::env::temp_dir().join(format!("huginn-pg-{}-{port}", std::process::id()));
        std::fs::create_dir_all(&dir).expect("scratch folder for Postgres");
        let _ = Command::new("chown").arg("postgres").arg(&dir).status();
        let status = Self::as_owner(&Self::bin("initdb"))
            .arg("-D")
            .arg(dir.join("data"))
            .args(["-A", "trust", "-U", "postgres"])
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .status()
            .expect("initdb");
        assert!(status.success(), "initdb failed");
        let pg = PrivatePostgres { port, dir };
        pg.up();
        pg
    }

    fn up(&self) {
        let options = format!(
            "-p {} -k {} -c listen_addresses=127.0.0.1 -c fsync=off",
            self.port,
            self.dir.display()
        );
        let status = Self::as_owner(&Self::bin("pg_ctl"))
            .arg("-D")
            .arg(self.dir.join("data"))
            .args(["-o", &options, "-l"])
            .arg(self.dir.join("log"))
            .args(["-w", "start"])
            .stdout(Stdio::null())
            .status()
            .expect("pg_ctl start");
        assert!(status.success(), "pg_ctl start failed");
    }

    /// Stops the server (connections are cut), waits `down`, starts it again.
    pub fn restart(&self, down: Duration) {
        self.stop("fast");
        std::thread::sleep(down);
        self.up();
    }

    fn stop(&self, mode: &str) {
        let _ = Self::as_owner(&Self::bin("pg_ctl"))
            .arg("-D")
            .arg(self.dir.join("data"))
            .args(["-m", mode, "-w", "stop"])
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .status();
    }

    pub fn url(&self) -> String {
        format!("postgres://postgres@127.0.0.1:{}/postgres", self.port)
    }

    pub fn query(&self, sql: &str) -> String {
        psql_in(&self.url(), sql)
    }
}

impl Drop for PrivatePostgres {
    fn drop(&mut self) {
        self.stop("immediate");
        let _ = std::fs::remove_dir_all(&self.dir);
    }
}

/// The body (with headers) of an HTTP/1.0 GET on 127.0.0.1: enough for `/metrics`.
pub fn http_get(port: u16, path: &str) -> String {
    use std::io::{Read, Write};
    let mut stream = std::net::TcpStream::connect(("127.0.0.1", port)).expect("connect");
    write!(stream, "GET {path} HTTP/1.0\r\nHost: 127.0.0.1\r\n\r\n").expect("send");
    let mut body = String::new();
    stream.read_to_string(&mut body).expect("read");
    body
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::io::{Read, Write};

    #[test]
    fn the_delay_proxy_passes_bytes_through_a_round_trip_later() {
        let echo = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
        let upstream = echo.local_addr().unwrap().to_string();
        std::thread::spawn(move || {
            let (mut conn, _) = echo.accept().unwrap();
            let mut buf = [0u8; 64];
            while let Ok(n @ 1..) = conn.read(&mut buf) {
                conn.write_all(&buf[..n]).unwrap();
            }
        });
        let proxy = DelayProxy::start(&upstream, Duration::from_millis(25));
        let mut client = std::net::TcpStream::connect(("127.0.0.1", proxy.port)).unwrap();
        let started = Instant::now();
        client.write_all(b"ping").unwrap();
        let mut answer = [0u8; 4];
        client.read_exact(&mut answer).unwrap();
        assert_eq!(&answer, b"ping");
        let took = started.elapsed();
        assert!(
            took >= Duration::from_millis(50),
            "a round trip took {took:?}, not 2 × 25 ms"
        );
    }
}
