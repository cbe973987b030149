//! `--bus` addresses: `sim:FILE.toml#ASSEMBLY` (`sim:#ASSEMBLY`: the bundled LWA-4P file), `socketcan:IFACE`,
//! `socketcand:HOST:PORT/CHANNEL`.

use std::fmt;
use std::path::PathBuf;
use std::str::FromStr;

/// A parsed bus address.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum BusAddr {
    /// In-process simulated bus running the modules of `assembly` from characterization `file`.
    Sim {
        /// Characterization file (TOML).
        file: PathBuf,
        /// Assembly name in that file.
        assembly: String,
    },
    /// Linux SocketCAN interface (e.g. `can0`, `vcan0`).
    SocketCan {
        /// Interface name.
        iface: String,
    },
    /// A socketcand server (e.g. `modrob sim --socketcand`).
    Socketcand {
        /// Host name or IP address (IPv6 in brackets: `[::1]`).
        host: String,
        /// TCP port.
        port: u16,
        /// Bus name to open on the server (e.g. `can0`).
        channel: String,
    },
}

/// What is wrong with a bus address.
#[derive(Clone, Debug, PartialEq, Eq, thiserror::Error)]
#[error(
    "bus address '{input}': {reason} (expected sim:FILE.toml#ASSEMBLY, socketcan:IFACE or socketcand:HOST:PORT/CHANNEL)"
)]
pub struct BusAddrError {
    /// The address as given.
    pub input: String,
    /// The problem.
    pub reason: String,
}

impl FromStr for BusAddr {
    type Err = BusAddrError;

    fn from_str(s: &str) -> Result<Self, Self::Err> {
        let fail = |reason: String| BusAddrError {
            input: s.to_string(),
            reason,
        };
        let (scheme, rest) = s
            .split_once(':')
            .ok_or_else(|| fail("missing scheme before ':'".into()))?;
        match scheme {
            "sim" => {
                let (file, assembly) = rest
                    .rsplit_once('#')
                    .ok_or_else(|| fail("missing '#ASSEMBLY' after the file".into()))?;
                if assembly.is_empty() {
                    return Err(fail("empty assembly name after '#'".into()));
                }
                // `sim:#ASSEMBLY`: an assembly of the bundled LWA-4P file.
                let file = if file.is_empty() {
                    modrob_records::default_modules()
                } else {
                    PathBuf::from(file)
                };
                Ok(BusAddr::Sim {
                    file,
                    assembly: assembly.to_string(),
                })
            }
            "socketcan" => {
                if rest.is_empty() {
                    return Err(fail("empty interface name".into()));
                }
                // Linux IFNAMSIZ is 16 including the terminating NUL.
                if rest.len() > 15 || rest.contains(['/', ' ', ':']) {
                    return Err(fail(format!(
                        "'{rest}' is not a network interface name (at most 15 characters, no '/', ':' or spaces)"
                    )));
                }
                Ok(BusAddr::SocketCan {
                    iface: rest.to_string(),
                })
            }
            "socketcand" => {
                let (hostport, channel) = rest
                    .split_once('/')
                    .ok_or_else(|| fail("missing '/CHANNEL' after HOST:PORT".into()))?;
                if channel.is_empty() || channel.contains([' ', '<', '>']) {
                    return Err(fail(format!("bad channel name '{channel}'")));
                }
                let (host, port) = hostport
                    .rsplit_once(':')
                    .ok_or_else(|| fail(format!("missing ':PORT' in '{hostport}'")))?;
                if host.is_empty() {
                    return Err(fail("empty host".into()));
                }
                let port: u16 =
                    port.parse().ok().filter(|p| *p != 0).ok_or_else(|| {
                        fail(format!("port '{port}' is not a number in 1..=65535"))
                    })?;
                let host = host
                    .strip_prefix('[')
                    .and_then(|h| h.strip_suffix(']'))
                    .unwrap_or(host);
                Ok(BusAddr::Socketcand {
                    host: host.to_string(),
                    port,
                    channel: channel.to_string(),
                })
            }
            other => Err(fail(format!("unknown scheme '{other}'"))),
        }
    }
}

impl fmt::Display for BusAddr {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            BusAddr::Sim { file, assembly } => write!(f, "sim:{}#{assembly}", file.display()),
            BusAddr::SocketCan { iface } => write!(f, "socketcan:{iface}"),
            BusAddr::Socketcand {
                host,
                port,
                channel,
            } if host.contains(':') => write!(f, "socketcand:[{host}]:{port}/{channel}"),
            BusAddr::Socketcand {
                host,
                port,
                channel,
            } => write!(f, "socketcand:{host}:{port}/{channel}"),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parses_the_three_forms() {
        assert_eq!(
            "sim:data/modules/schunk-lwa4p.toml#I".parse(),
            Ok(BusAddr::Sim {
                file: "data/modules/schunk-lwa4p.toml".into(),
                assembly: "I".into()
            })
        );
        assert_eq!(
            "socketcan:vcan0".parse(),
            Ok(BusAddr::SocketCan {
                iface: "vcan0".into()
            })
        );
        assert_eq!(
            "socketcand:127.0.0.1:29536/can0".parse(),
            Ok(BusAddr::Socketcand {
                host: "127.0.0.1".into(),
                port: 29536,
                channel: "can0".into()
            })
        );
        assert_eq!(
            "socketcand:[::1]:29536/can0".parse::<BusAddr>().unwrap(),
            BusAddr::Socketcand {
                host: "::1".into(),
                port: 29536,
                channel: "can0".into()
            }
        );
    }

    #[test]
    fn display_round_trips() {
        for s in [
            "sim:a b/c.toml#II",
            "socketcan:can0",
            "socketcand:localhost:1/vcan0",
            "socketcand:[::1]:29536/can0",
        ] {
            assert_eq!(s.parse::<BusAddr>().unwrap().to_string(), s);
        }
    }

    #[test]
    fn errors_say_what_is_wrong() {
        let reason = |s: &str| s.parse::<BusAddr>().unwrap_err().reason;
        assert_eq!(reason("can0"), "missing scheme before ':'");
        assert_eq!(
            reason("sim:file.toml"),
            "missing '#ASSEMBLY' after the file"
        );
        assert_eq!(reason("sim:file.toml#"), "empty assembly name after '#'");
        assert_eq!(
            "sim:#II".parse::<BusAddr>().unwrap(),
            BusAddr::Sim {
                file: "<bundled schunk-lwa4p.toml>".into(),
                assembly: "II".into()
            }
        );
        assert_eq!(reason("serial:/dev/tty"), "unknown scheme 'serial'");
        assert!(reason("socketcan:averyveryverylongname").contains("interface name"));
        assert_eq!(
            reason("socketcand:host:80"),
            "missing '/CHANNEL' after HOST:PORT"
        );
        assert_eq!(reason("socketcand:host/can0"), "missing ':PORT' in 'host'");
        assert!(reason("socketcand:host:99999/can0").contains("'99999'"));
        assert!(reason("socketcand:host:0/can0").contains("1..=65535"));
        let e = "x:y".parse::<BusAddr>().unwrap_err().to_string();
        assert!(
            e.starts_with("bus address 'x:y': unknown scheme 'x'"),
            "{e}"
        );
    }
}
