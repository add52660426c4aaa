//! Diagnostics that may be undefined — the `R²` of a parameter whose every value is the same
//! (a study of one scan posted again and again), the median of no folds — are NaN in memory.
//! serde_json writes a non-finite number as `null` and then refuses to read it back as a
//! number, so the model file would not reopen. These fields are written as `null` when not
//! finite and read back from `null` as NaN (`#[serde(with = "undefined")]`).

use serde::{Deserialize, Deserializer, Serializer};

pub fn serialize<S: Serializer>(v: &f64, s: S) -> Result<S::Ok, S::Error> {
    if v.is_finite() {
        s.serialize_f64(*v)
    } else {
        s.serialize_none()
    }
}

pub fn deserialize<'de, D: Deserializer<'de>>(d: D) -> Result<f64, D::Error> {
    Ok(Option::<f64>::deserialize(d)?.unwrap_or(f64::NAN))
}

#[cfg(test)]
mod tests {
    use serde::{Deserialize, Serialize};

    #[derive(Serialize, Deserialize)]
    struct R {
        #[serde(with = "super")]
        r2: f64,
    }

    /// A number round-trips bit for bit; NaN and ±∞ are written as `null` and read as NaN.
    #[test]
    fn undefined_values_round_trip_as_null() {
        for v in [0.25, -1.0e-300, 0.0, 1.0 - 1e-16] {
            let text = serde_json::to_string(&R { r2: v }).unwrap();
            let back: R = serde_json::from_str(&text).unwrap();
            assert_eq!(back.r2.to_bits(), v.to_bits(), "{text}");
        }
        for v in [f64::NAN, f64::INFINITY, f64::NEG_INFINITY] {
            let text = serde_json::to_string(&R { r2: v }).unwrap();
            assert_eq!(text, r#"{"r2":null}"#);
            let back: R = serde_json::from_str(&text).unwrap();
            assert!(back.r2.is_nan());
        }
        assert!(serde_json::from_str::<R>(r#"{"r2":"x"}"#).is_err());
    }
}
