//! `redis://HOST:PORT[/DB]`: Optuna's JournalRedisBackend layout. The same records as the file
//! journal, at `{prefix}:log:{n}`, numbered by `{prefix}:log_number` (SETNX -1, then INCR), each
//! appended atomically by the same Lua script Optuna evaluates; `{prefix}:snapshot` (a Python
//! pickle of Optuna's replay state) is neither read nor written: replaying the log gives the same
//! state. A small synchronous RESP2 client over one TCP connection; a lost connection is an
//! error naming the server, and everything appended before it stays in Redis.

use std::io::{BufRead, BufReader, Read, Write};
use std::net::TcpStream;
use std::time::{Duration, Instant};

use crate::journal::{Backend, StorageError};
use crate::pyjson::{self, Value};

/// The script Optuna's append_logs evaluates (non-cluster mode), so both allocate log numbers
/// the same way.
const APPEND_SCRIPT: &str =
    "local i = redis.call('incr', string.format('%s:log_number', ARGV[1])) \
                             redis.call('set', string.format('%s:log:%d', ARGV[1], i), ARGV[2])";

/// How long a record whose number is allocated may stay missing (a cluster-mode writer between
/// INCR and SET) before reading fails; Optuna waits forever.
const MISSING_RECORD_WAIT: Duration = Duration::from_secs(30);

// Payloads other than errors and bulk strings are only shown in messages (via Debug).
#[allow(dead_code)]
#[derive(Debug)]
enum Reply {
    Simple(String),
    Error(String),
    Int(i64),
    Bulk(Option<Vec<u8>>),
    Array(Option<Vec<Reply>>),
}

pub struct RedisBackend {
    url: String,
    server: String,
    prefix: String,
    conn: BufReader<TcpStream>,
}

/// (host:port, db, password) from a redis-py style URL.
fn parse_url(url: &str) -> Result<(String, i64, Option<String>), String> {
    let rest = url.strip_prefix("redis://").ok_or("expected redis://HOST:PORT[/DB]")?;
    let (auth, rest) = match rest.rsplit_once('@') {
        Some((a, r)) => (Some(a), r),
        None => (None, rest),
    };
    let (hostport, db) = match rest.split_once('/') {
        Some((h, d)) if !d.is_empty() => {
            (h, d.parse::<i64>().map_err(|_| format!("database {d:?} is not a number"))?)
        }
        Some((h, _)) => (h, 0),
        None => (rest, 0),
    };
    if hostport.is_empty() {
        return Err("no host".into());
    }
    let hostport =
        if hostport.contains(':') { hostport.to_string() } else { format!("{hostport}:6379") };
    let (_, port) = hostport.rsplit_once(':').expect("has a colon");
    port.parse::<u16>().map_err(|_| format!("port {port:?} is not a number"))?;
    let password =
        auth.map(|a| a.split_once(':').map_or(a, |(_, p)| p).to_string()).filter(|p| !p.is_empty());
    Ok((hostport, db, password))
}

impl RedisBackend {
    pub fn connect(url: &str, prefix: &str) -> Result<RedisBackend, StorageError> {
        let (server, db, password) = parse_url(url)
            .map_err(|message| StorageError::Url { url: url.to_string(), message })?;
        let stream = TcpStream::connect(&server).map_err(|e| StorageError::Io {
            path: format!("redis {server}"),
            message: format!("cannot connect: {e}"),
        })?;
        stream.set_nodelay(true).ok();
        stream.set_read_timeout(Some(Duration::from_secs(30))).ok();
        let mut b = RedisBackend {
            url: url.to_string(),
            server,
            prefix: prefix.to_string(),
            conn: BufReader::new(stream),
        };
        if let Some(p) = password {
            b.command(&[b"AUTH", p.as_bytes()])?;
        }
        if db != 0 {
            b.command(&[b"SELECT", db.to_string().as_bytes()])?;
        }
        Ok(b)
    }

    fn err(&self, message: String) -> StorageError {
        StorageError::Io { path: format!("redis {}", self.server), message }
    }

    fn command(&mut self, args: &[&[u8]]) -> Result<Reply, StorageError> {
        let mut out = format!("*{}\r\n", args.len()).into_bytes();
        for a in args {
            out.extend_from_slice(format!("${}\r\n", a.len()).as_bytes());
            out.extend_from_slice(a);
            out.extend_from_slice(b"\r\n");
        }
        self.conn
            .get_mut()
            .write_all(&out)
            .map_err(|e| self.err(format!("connection lost: {e}")))?;
        match self.reply()? {
            Reply::Error(e) => Err(self.err(format!("{}: {e}", String::from_utf8_lossy(args[0])))),
            r => Ok(r),
        }
    }

    fn line(&mut self) -> Result<String, StorageError> {
        let mut l = String::new();
        let n =
            self.conn.read_line(&mut l).map_err(|e| self.err(format!("connection lost: {e}")))?;
        if n == 0 {
            return Err(self.err("connection closed by the server".into()));
        }
        Ok(l.trim_end_matches(['\r', '\n']).to_string())
    }

    fn reply(&mut self) -> Result<Reply, StorageError> {
        let l = self.line()?;
        let (kind, rest) = l.split_at(1.min(l.len()));
        let int = |s: &str| s.parse::<i64>().map_err(|_| format!("bad reply {l:?}"));
        Ok(match kind {
            "+" => Reply::Simple(rest.to_string()),
            "-" => Reply::Error(rest.to_string()),
            ":" => Reply::Int(int(rest).map_err(|m| self.err(m))?),
            "$" => {
                let n = int(rest).map_err(|m| self.err(m))?;
                if n < 0 {
                    Reply::Bulk(None)
                } else {
                    let mut buf = vec![0u8; n as usize + 2];
                    self.conn
                        .read_exact(&mut buf)
                        .map_err(|e| self.err(format!("connection lost: {e}")))?;
                    buf.truncate(n as usize);
                    Reply::Bulk(Some(buf))
                }
            }
            "*" => {
                let n = int(rest).map_err(|m| self.err(m))?;
                if n < 0 {
                    Reply::Array(None)
                } else {
                    let mut v = Vec::with_capacity(n as usize);
                    for _ in 0..n {
                        v.push(self.reply()?);
                    }
                    Reply::Array(Some(v))
                }
            }
            _ => return Err(self.err(format!("not a RESP reply: {l:?}"))),
        })
    }

    fn get(&mut self, key: &str) -> Result<Option<Vec<u8>>, StorageError> {
        match self.command(&[b"GET", key.as_bytes()])? {
            Reply::Bulk(b) => Ok(b),
            r => Err(self.err(format!("GET {key}: unexpected reply {r:?}"))),
        }
    }
}

impl Backend for RedisBackend {
    fn read_from(&mut self, from: usize) -> Result<Vec<Value>, StorageError> {
        let key = format!("{}:log_number", self.prefix);
        let Some(max) = self.get(&key)? else { return Ok(Vec::new()) };
        let max: i64 = String::from_utf8_lossy(&max)
            .parse()
            .map_err(|_| self.err(format!("{key} is not an integer")))?;
        let mut out = Vec::new();
        for n in from as i64..=max {
            let rkey = format!("{}:log:{n}", self.prefix);
            let started = Instant::now();
            let mut sleep = Duration::from_millis(100);
            let raw = loop {
                if let Some(b) = self.get(&rkey)? {
                    break b;
                }
                if started.elapsed() > MISSING_RECORD_WAIT {
                    return Err(self.err(format!(
                        "{rkey} is still missing after {} s",
                        MISSING_RECORD_WAIT.as_secs()
                    )));
                }
                std::thread::sleep(sleep);
                sleep = (sleep * 2).min(Duration::from_secs(10));
            };
            let parsed = std::str::from_utf8(&raw)
                .map_err(|e| e.to_string())
                .and_then(|s| pyjson::parse(s).map_err(|e| e.to_string()));
            match parsed {
                Ok(v) => out.push(v),
                // As Optuna: only the newest record may be unreadable (it is then not consumed).
                Err(_) if n == max => break,
                Err(message) => {
                    return Err(StorageError::Garbled {
                        path: format!("{} ({rkey})", self.url),
                        line: n as usize + 1,
                        message,
                    })
                }
            }
        }
        Ok(out)
    }

    fn append(&mut self, records: &[Value]) -> Result<(), StorageError> {
        let key = format!("{}:log_number", self.prefix);
        self.command(&[b"SETNX", key.as_bytes(), b"-1"])?;
        for r in records {
            // json.dumps(log) with Python's default separators, byte for byte what Optuna writes.
            let text = r.to_json_spaced();
            self.command(&[
                b"EVAL",
                APPEND_SCRIPT.as_bytes(),
                b"0",
                self.prefix.clone().as_bytes(),
                text.as_bytes(),
            ])?;
        }
        Ok(())
    }

    fn describe(&self) -> String {
        if self.prefix.is_empty() {
            self.url.clone()
        } else {
            format!("{} (prefix {:?})", self.url, self.prefix)
        }
    }
}

#[cfg(test)]
mod tests {
    use super::parse_url;

    #[test]
    fn urls_as_redis_py_reads_them() {
        assert_eq!(
            parse_url("redis://127.0.0.1:6390").unwrap(),
            ("127.0.0.1:6390".into(), 0, None)
        );
        assert_eq!(parse_url("redis://h/3").unwrap(), ("h:6379".into(), 3, None));
        assert_eq!(parse_url("redis://:pw@h:1/2").unwrap(), ("h:1".into(), 2, Some("pw".into())));
        assert!(parse_url("redis://h:port").is_err());
        assert!(parse_url("redis://h:1/x").is_err());
        assert!(parse_url("redis://").is_err());
    }
}
