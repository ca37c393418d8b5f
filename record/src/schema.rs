//! JSON schemas of keyest's own channels: Foxglove's plot and raw-message panels list a
//! channel's fields from them, and any MCAP reader can decode the messages without keyest.

use serde_json::json;

/// A JSON schema of an object with `(field, type)` properties. Types: `number`, `integer`,
/// `string`, `boolean`, `number[]`, `string[]`, `timestamp` (Foxglove's `{sec, nsec}`),
/// `number{}` (names to numbers) and `pairs` (a list of `[name, number]`).
pub fn object_schema(fields: &[(&str, &str)]) -> String {
    let properties: serde_json::Map<String, serde_json::Value> = fields
        .iter()
        .map(|&(name, ty)| {
            let t = match ty {
                "number[]" => json!({"type": "array", "items": {"type": "number"}}),
                "string[]" => json!({"type": "array", "items": {"type": "string"}}),
                "timestamp" => json!({"type": "object", "properties": {
                    "sec": {"type": "integer"}, "nsec": {"type": "integer"}}}),
                "number{}" => json!({"type": "object", "additionalProperties": {"type": "number"}}),
                "pairs" => json!({"type": "array", "items": {"type": "array",
                    "prefixItems": [{"type": "string"}, {"type": "number"}]}}),
                other => json!({"type": other}),
            };
            (name.to_string(), t)
        })
        .collect();
    json!({"type": "object", "properties": properties}).to_string()
}

/// Foxglove's `{sec, nsec}` stamp of Unix-epoch nanoseconds, as JSON.
pub fn json_stamp(t_ns: u64) -> serde_json::Value {
    json!({"sec": t_ns / 1_000_000_000, "nsec": t_ns % 1_000_000_000})
}

/// The same stamp in Foxglove's typed messages (saturating past 2106).
pub fn stamp(t_ns: u64) -> foxglove::messages::Timestamp {
    let sec = u32::try_from(t_ns / 1_000_000_000).unwrap_or(u32::MAX);
    foxglove::messages::Timestamp::new(sec, (t_ns % 1_000_000_000) as u32)
}
