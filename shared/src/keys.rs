//! The Zenoh key space, built in this one place.
//!
//! | key | what |
//! |---|---|
//! | `airdata/<vehicle>/sensors` | raw sensor frames ([`crate::wire`], kind 1) |
//! | `airdata/<vehicle>/estimate/<estimator>` | estimates ([`crate::wire`], kind 2) |
//! | `airdata/<vehicle>/status` | health, rates, counters, estimator epochs ([`crate::protocol::Status`]) |
//! | `airdata/<vehicle>/alive` | liveliness token while the node runs |
//! | `airdata/<vehicle>/end` | end of a flight, the node's last message ([`crate::protocol::EndOfFlight`]) |
//! | `airdata/<vehicle>/control/restart/<estimator or all>` | queryable: restart, reply has the new epochs |
//! | `airdata/<vehicle>/control/config` | queryable: the node's configuration |
//! | `airdata/<vehicle>/control/ack` | queryable: a ground station holds the whole flight ([`crate::protocol::EndAck`]) |
//!
//! Vehicle ids are 1 to 64 characters of `A-Z a-z 0-9 _ -`, so that they can never form a
//! wildcard or another key segment.

/// First segment of every key.
pub const ROOT: &str = "airdata";

/// Why a vehicle id or key was refused.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum KeyError {
    /// Not 1..=64 of `A-Za-z0-9_-`.
    #[error("invalid vehicle id '{0}': use 1 to 64 characters of A-Z, a-z, 0-9, '_' and '-'")]
    InvalidVehicle(String),
    /// Not a key of this key space.
    #[error("'{0}' is not an airdata key")]
    NotOurs(String),
    /// Not a vehicle pattern.
    #[error("invalid vehicle pattern '{0}': use vehicle-id characters with '*' wildcards (e.g. 'fleet-a*'), or 'airdata/<that>/**'")]
    InvalidPattern(String),
}

/// Checks a vehicle id.
pub fn check_vehicle(id: &str) -> Result<(), KeyError> {
    let ok = !id.is_empty()
        && id.len() <= 64
        && id
            .chars()
            .all(|c| c.is_ascii_alphanumeric() || c == '_' || c == '-');
    if ok {
        Ok(())
    } else {
        Err(KeyError::InvalidVehicle(id.to_string()))
    }
}

/// `airdata/<vehicle>/sensors`.
pub fn sensors(vehicle: &str) -> String {
    format!("{ROOT}/{vehicle}/sensors")
}

/// `airdata/<vehicle>/estimate/<estimator>`.
pub fn estimate(vehicle: &str, estimator: &str) -> String {
    format!("{ROOT}/{vehicle}/estimate/{estimator}")
}

/// `airdata/<vehicle>/estimate/*`.
pub fn estimates(vehicle: &str) -> String {
    format!("{ROOT}/{vehicle}/estimate/*")
}

/// A vehicle's high-rate keys: its raw frames, then each estimator's estimates in the
/// order given.
pub fn data_keys<'a>(vehicle: &str, estimators: impl IntoIterator<Item = &'a str>) -> Vec<String> {
    std::iter::once(sensors(vehicle))
        .chain(estimators.into_iter().map(|e| estimate(vehicle, e)))
        .collect()
}

/// `airdata/<vehicle>/status`.
pub fn status(vehicle: &str) -> String {
    format!("{ROOT}/{vehicle}/status")
}

/// `airdata/<vehicle>/end`.
pub fn end(vehicle: &str) -> String {
    format!("{ROOT}/{vehicle}/end")
}

/// `airdata/<vehicle>/alive`.
pub fn alive(vehicle: &str) -> String {
    format!("{ROOT}/{vehicle}/alive")
}

/// `airdata/<vehicle>/control/**` (what the node's queryable answers).
pub fn control(vehicle: &str) -> String {
    format!("{ROOT}/{vehicle}/control/**")
}

/// `airdata/<vehicle>/control/restart/<estimator>`; `all` restarts every estimator.
pub fn control_restart(vehicle: &str, estimator: &str) -> String {
    format!("{ROOT}/{vehicle}/control/restart/{estimator}")
}

/// `airdata/<vehicle>/control/config`.
pub fn control_config(vehicle: &str) -> String {
    format!("{ROOT}/{vehicle}/control/config")
}

/// `airdata/<vehicle>/control/ack`.
pub fn control_ack(vehicle: &str) -> String {
    format!("{ROOT}/{vehicle}/control/ack")
}

/// Which vehicles a ground station follows: a vehicle id in which `*` stands for any run
/// of id characters (`fleet-a*`, `*-survey`, `*` for every vehicle). Partitions a fleet
/// between ground stations: `ground serve --vehicles 'fleet-a*'`.
///
/// In Zenoh's key expressions a `*` inside a segment is written `$*`; [`Self::sensors`]
/// and the other keys are built in that form.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct VehiclePattern(String);

impl Default for VehiclePattern {
    fn default() -> Self {
        Self("*".into())
    }
}

impl std::fmt::Display for VehiclePattern {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(&self.0)
    }
}

impl std::str::FromStr for VehiclePattern {
    type Err = KeyError;

    /// `fleet-a*`, or the whole key expression `airdata/fleet-a*/**` (or `airdata/fleet-a*`).
    fn from_str(s: &str) -> Result<Self, KeyError> {
        let bad = || KeyError::InvalidPattern(s.to_string());
        let p = match s.strip_prefix("airdata/") {
            Some(rest) => rest.strip_suffix("/**").unwrap_or(rest),
            None => s,
        };
        let literal = p.replace('*', "");
        let ok = !p.is_empty()
            && p.len() <= 64
            && !p.contains("**")
            && (literal.is_empty() || check_vehicle(&literal).is_ok());
        if ok {
            Ok(Self(p.to_string()))
        } else {
            Err(bad())
        }
    }
}

impl VehiclePattern {
    /// Every vehicle.
    pub fn all() -> Self {
        Self::default()
    }

    /// The pattern as the user wrote it (`fleet-a*`).
    pub fn as_str(&self) -> &str {
        &self.0
    }

    /// The vehicle segment in Zenoh's form (`fleet-a$*`, or `*`).
    fn segment(&self) -> String {
        if self.0 == "*" {
            "*".into()
        } else {
            self.0.replace('*', "$*")
        }
    }

    /// `airdata/<pattern>/alive`.
    pub fn alive(&self) -> String {
        alive(&self.segment())
    }

    /// `airdata/<pattern>/sensors`.
    pub fn sensors(&self) -> String {
        sensors(&self.segment())
    }

    /// `airdata/<pattern>/estimate/*`.
    pub fn estimates(&self) -> String {
        estimates(&self.segment())
    }

    /// `airdata/<pattern>/status`.
    pub fn status(&self) -> String {
        status(&self.segment())
    }

    /// `airdata/<pattern>/end`.
    pub fn end(&self) -> String {
        end(&self.segment())
    }

    /// Whether a vehicle id is one of the pattern's.
    pub fn matches(&self, vehicle: &str) -> bool {
        glob(self.0.as_bytes(), vehicle.as_bytes())
    }
}

/// `*` matches any run (also empty) of bytes. Greedy with one backtrack point (the last
/// `*`): linear in practice, at worst the product of the lengths, never exponential.
fn glob(p: &[u8], s: &[u8]) -> bool {
    let (mut i, mut j) = (0, 0);
    let mut star: Option<(usize, usize)> = None;
    while j < s.len() {
        if i < p.len() && p[i] == b'*' {
            star = Some((i, j));
            i += 1;
        } else if i < p.len() && p[i] == s[j] {
            i += 1;
            j += 1;
        } else if let Some((si, sj)) = star {
            // the last star takes one more byte
            i = si + 1;
            j = sj + 1;
            star = Some((si, sj + 1));
        } else {
            return false;
        }
    }
    p[i..].iter().all(|&c| c == b'*')
}

/// A parsed key of this key space.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Key<'a> {
    /// Raw frames of a vehicle.
    Sensors(&'a str),
    /// An estimate: (vehicle, estimator).
    Estimate(&'a str, &'a str),
    /// Status of a vehicle.
    Status(&'a str),
    /// Liveliness of a vehicle.
    Alive(&'a str),
    /// End of a vehicle's flight.
    End(&'a str),
    /// A restart request: (vehicle, estimator or `all`).
    Restart(&'a str, &'a str),
    /// A configuration request.
    Config(&'a str),
    /// An end-of-flight acknowledgement.
    Ack(&'a str),
}

/// Parses a concrete key.
pub fn parse(key: &str) -> Result<Key<'_>, KeyError> {
    let not = || KeyError::NotOurs(key.to_string());
    let mut it = key.split('/');
    if it.next() != Some(ROOT) {
        return Err(not());
    }
    let vehicle = it.next().ok_or_else(not)?;
    check_vehicle(vehicle).map_err(|_| not())?;
    let rest: Vec<&str> = it.collect();
    match rest.as_slice() {
        ["sensors"] => Ok(Key::Sensors(vehicle)),
        ["estimate", e] => Ok(Key::Estimate(vehicle, e)),
        ["status"] => Ok(Key::Status(vehicle)),
        ["alive"] => Ok(Key::Alive(vehicle)),
        ["end"] => Ok(Key::End(vehicle)),
        ["control", "restart", e] => Ok(Key::Restart(vehicle, e)),
        ["control", "config"] => Ok(Key::Config(vehicle)),
        ["control", "ack"] => Ok(Key::Ack(vehicle)),
        _ => Err(not()),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn keys_round_trip_through_parse() {
        let v = "x8-01";
        assert_eq!(parse(&sensors(v)), Ok(Key::Sensors(v)));
        assert_eq!(
            parse(&estimate(v, "wenz2016")),
            Ok(Key::Estimate(v, "wenz2016"))
        );
        assert_eq!(parse(&status(v)), Ok(Key::Status(v)));
        assert_eq!(parse(&alive(v)), Ok(Key::Alive(v)));
        assert_eq!(parse(&end(v)), Ok(Key::End(v)));
        assert_eq!(
            parse(&control_restart(v, "all")),
            Ok(Key::Restart(v, "all"))
        );
        assert_eq!(parse(&control_config(v)), Ok(Key::Config(v)));
        assert_eq!(parse(&control_ack(v)), Ok(Key::Ack(v)));
        assert!(parse("other/x/sensors").is_err());
        // the wildcards match exactly the keys they name
        let every = VehiclePattern::all();
        for (all, one) in [
            (every.alive(), alive(v)),
            (every.sensors(), sensors(v)),
            (every.estimates(), estimate(v, "wenz2016")),
            (every.status(), status(v)),
            (every.end(), end(v)),
        ] {
            let pattern: Vec<&str> = all.split('/').collect();
            let key: Vec<&str> = one.split('/').collect();
            assert_eq!(pattern.len(), key.len(), "{all}");
            assert!(
                pattern.iter().zip(&key).all(|(p, k)| *p == "*" || p == k),
                "{all}"
            );
        }
        assert!(parse("airdata/x/unknown").is_err());
    }

    #[test]
    fn vehicle_patterns_parse_match_and_build_keys() {
        let p: VehiclePattern = "fleet-a*".parse().unwrap();
        assert_eq!(p.sensors(), "airdata/fleet-a$*/sensors");
        assert_eq!(p.estimates(), "airdata/fleet-a$*/estimate/*");
        for same in ["airdata/fleet-a*/**", "airdata/fleet-a*"] {
            assert_eq!(same.parse::<VehiclePattern>().unwrap(), p);
        }
        assert!(p.matches("fleet-a") && p.matches("fleet-a-07"));
        assert!(!p.matches("fleet-b-01") && !p.matches("xfleet-a"));
        let all = VehiclePattern::all();
        assert_eq!(all.sensors(), "airdata/*/sensors");
        assert_eq!(all.alive(), "airdata/*/alive");
        assert_eq!(all.estimates(), "airdata/*/estimate/*");
        assert_eq!(all.status(), "airdata/*/status");
        assert_eq!(all.end(), "airdata/*/end");
        assert!(all.matches("x8-01"));
        let mid: VehiclePattern = "*-survey-*".parse().unwrap();
        assert!(mid.matches("a-survey-1") && !mid.matches("a-surve-1"));
        assert!(mid.matches("-survey-") && mid.matches("x-survey-survey-y"));
        let stars: VehiclePattern = "a*b*c".parse().unwrap();
        assert!(stars.matches("abc") && stars.matches("a-b-b-c") && !stars.matches("a-c-b"));
        // many stars against a long id that fails at the end: no exponential backtracking
        let hostile: VehiclePattern = "*a".repeat(31).parse().unwrap();
        assert!(!hostile.matches(&format!("{}b", "a".repeat(62))));
        assert!(hostile.matches(&"a".repeat(62)));
        for bad in [
            "",
            "**",
            "a**",
            "a/b",
            "a b",
            "x$y",
            "airdata/a/b/**",
            &"x".repeat(65),
        ] {
            assert!(bad.parse::<VehiclePattern>().is_err(), "{bad}");
        }
    }

    #[test]
    fn vehicle_ids_cannot_form_wildcards() {
        for bad in ["", "a/b", "*", "**", "a*", "x$y", "a b", &"x".repeat(65)] {
            assert!(check_vehicle(bad).is_err(), "{bad}");
        }
        for good in ["sim-1", "X8_02", "a"] {
            assert!(check_vehicle(good).is_ok());
        }
    }
}
