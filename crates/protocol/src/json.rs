//! JSON numbers as clients write them: JSON does not tell `3.0` from `3` (nor does the JSON
//! Schema of the OpenAPI document: both are integers), so every decoder of client JSON — HTTP
//! bodies and WebSocket messages alike — reads whole numbers written with a fraction or an
//! exponent as integers wherever one is expected ([`whole_numbers_as_integers`]).

/// Rewrites every number of `v` that is a whole number in the range of `i64` or `u64` but was
/// written with a fraction or an exponent (`3.0`, `1e3`) as that integer.
pub fn whole_numbers_as_integers(v: &mut serde_json::Value) {
    use serde_json::Value;
    match v {
        Value::Number(n) if n.is_f64() => {
            let x = n.as_f64().unwrap_or(f64::NAN);
            // -2^63 and 2^64 are exact in f64. An integer literal outside the integer types
            // is read as a float that rounds to a bound or beyond, so the open range leaves it
            // a float (and refused where an integer is expected).
            if x.fract() == 0.0 && x > -9.223_372_036_854_776e18 && x < 1.844_674_407_370_955_2e19 {
                *v = if x < 0.0 {
                    Value::from(x as i64)
                } else {
                    Value::from(x as u64)
                };
            }
        }
        Value::Array(a) => a.iter_mut().for_each(whole_numbers_as_integers),
        Value::Object(o) => o.values_mut().for_each(whole_numbers_as_integers),
        _ => {}
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    /// Parses `text` with whole numbers read as integers.
    fn parse<T: serde::de::DeserializeOwned>(text: &str) -> Result<T, serde_json::Error> {
        let mut v: serde_json::Value = serde_json::from_str(text)?;
        whole_numbers_as_integers(&mut v);
        serde_json::from_value(v)
    }

    #[test]
    fn whole_numbers_with_a_fraction_are_integers() {
        #[derive(serde::Deserialize, Debug, PartialEq)]
        struct T {
            t: u64,
            d: [i64; 2],
            x: f64,
        }
        let t: T = parse(r#"{"t": 3.0, "d": [-2.0, 1e3], "x": 0.5}"#).unwrap();
        assert_eq!(
            t,
            T {
                t: 3,
                d: [-2, 1000],
                x: 0.5
            }
        );
        // An integer literal beyond i64 is not clamped into it.
        assert!(parse::<T>(r#"{"t": 1, "d": [-9223372036854775809, 0], "x": 1}"#).is_err());
        // A fraction is still not an integer.
        assert!(parse::<T>(r#"{"t": 3.5, "d": [0, 0], "x": 1}"#).is_err());
    }
}
