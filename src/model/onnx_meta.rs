//! `metadata_props` read straight from an ONNX file's protobuf, so that every backend sees the
//! same metadata without asking its runtime.

/// `metadata_props[key]` of an ONNX `ModelProto` (the last entry with that key, as ONNX Runtime
/// reads it), straight from the protobuf: `ModelProto` field 14 holds `StringStringEntryProto`s
/// (field 1 the key, field 2 the value). Every other top-level field, the graph included, is
/// skipped unread. An error means the bytes are not a `ModelProto` with a graph.
pub fn onnx_metadata(bytes: &[u8], key: &str) -> Result<Option<String>, String> {
    const GRAPH: u64 = 7;
    const METADATA_PROPS: u64 = 14;
    let mut reader = Proto { bytes, at: 0 };
    let mut found = None;
    let mut has_graph = false;
    while !reader.done() {
        let (field, wire) = reader.key()?;
        match (field, wire) {
            (METADATA_PROPS, Wire::Len) => {
                let entry = reader.len_delimited()?;
                let (k, v) = string_pair(entry)?;
                if k == key.as_bytes() {
                    let text = String::from_utf8(v.to_vec())
                        .map_err(|_| format!("the value of `{key}` is not UTF-8"))?;
                    found = Some(text);
                }
            }
            (GRAPH, Wire::Len) => {
                reader.len_delimited()?;
                has_graph = true;
            }
            _ => reader.skip(wire)?,
        }
    }
    if !has_graph {
        return Err("no graph".into());
    }
    Ok(found)
}

/// Key (field 1) and value (field 2) of a `StringStringEntryProto`; absent ones are empty.
fn string_pair(bytes: &[u8]) -> Result<(&[u8], &[u8]), String> {
    let mut reader = Proto { bytes, at: 0 };
    let (mut key, mut value): (&[u8], &[u8]) = (&[], &[]);
    while !reader.done() {
        match reader.key()? {
            (1, Wire::Len) => key = reader.len_delimited()?,
            (2, Wire::Len) => value = reader.len_delimited()?,
            (_, wire) => reader.skip(wire)?,
        }
    }
    Ok((key, value))
}

/// Protobuf wire types (groups, long deprecated, are not accepted).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Wire {
    Varint,
    Fixed64,
    Len,
    Fixed32,
}

/// A cursor over protobuf bytes; every read is bounds-checked.
struct Proto<'a> {
    bytes: &'a [u8],
    at: usize,
}

impl<'a> Proto<'a> {
    fn done(&self) -> bool {
        self.at >= self.bytes.len()
    }

    fn varint(&mut self) -> Result<u64, String> {
        let mut value = 0u64;
        for shift in (0..64).step_by(7) {
            let byte = *self
                .bytes
                .get(self.at)
                .ok_or_else(|| format!("truncated at byte {}", self.at))?;
            self.at += 1;
            value |= u64::from(byte & 0x7f) << shift;
            if byte & 0x80 == 0 {
                return Ok(value);
            }
        }
        Err(format!("a varint longer than 10 bytes at byte {}", self.at))
    }

    fn key(&mut self) -> Result<(u64, Wire), String> {
        let at = self.at;
        let key = self.varint()?;
        let wire = match key & 7 {
            0 => Wire::Varint,
            1 => Wire::Fixed64,
            2 => Wire::Len,
            5 => Wire::Fixed32,
            other => return Err(format!("wire type {other} at byte {at}")),
        };
        let field = key >> 3;
        if field == 0 {
            return Err(format!("field number 0 at byte {at}"));
        }
        Ok((field, wire))
    }

    fn take(&mut self, n: u64) -> Result<&'a [u8], String> {
        let end = usize::try_from(n)
            .ok()
            .and_then(|n| self.at.checked_add(n))
            .filter(|&end| end <= self.bytes.len())
            .ok_or_else(|| format!("a field of {n} bytes runs past the end at byte {}", self.at))?;
        let slice = &self.bytes[self.at..end];
        self.at = end;
        Ok(slice)
    }

    fn len_delimited(&mut self) -> Result<&'a [u8], String> {
        let n = self.varint()?;
        self.take(n)
    }

    fn skip(&mut self, wire: Wire) -> Result<(), String> {
        match wire {
            Wire::Varint => self.varint().map(drop),
            Wire::Fixed64 => self.take(8).map(drop),
            Wire::Fixed32 => self.take(4).map(drop),
            Wire::Len => self.len_delimited().map(drop),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::contract::METADATA_KEY;

    #[test]
    fn reads_metadata_props_from_the_protobuf() {
        // A hand-made ModelProto: ir_version 8, a graph (skipped unread), two metadata entries
        // with the same key (the last wins, as in ONNX Runtime) and one with another key.
        fn entry(key: &str, value: &str) -> Vec<u8> {
            let mut e = vec![0x0a, key.len() as u8];
            e.extend(key.as_bytes());
            e.extend([0x12, value.len() as u8]);
            e.extend(value.as_bytes());
            let mut field = vec![0x72, e.len() as u8]; // field 14, length-delimited
            field.extend(e);
            field
        }
        let mut model = vec![0x08, 0x08]; // ir_version = 8
        model.extend([0x3a, 0x03, 0x01, 0x02, 0x03]); // graph: 3 opaque bytes
        model.extend(entry(METADATA_KEY, "{\"old\":1}"));
        model.extend(entry("other", "x"));
        model.extend(entry(METADATA_KEY, "{\"new\":2}"));
        assert_eq!(
            onnx_metadata(&model, METADATA_KEY).unwrap().as_deref(),
            Some("{\"new\":2}")
        );
        assert_eq!(onnx_metadata(&model, "missing").unwrap(), None);
        // Not a model: text, a truncated field, no graph.
        assert!(onnx_metadata(b"this is not a protobuf\n", METADATA_KEY).is_err());
        assert!(onnx_metadata(&model[..model.len() - 3], METADATA_KEY).is_err());
        assert!(onnx_metadata(&[0x08, 0x08], METADATA_KEY).is_err());
        assert!(onnx_metadata(
            &[0x3a, 0xff, 0xff, 0xff, 0xff, 0xff, 0xff, 0xff, 0xff, 0xff, 0x01],
            METADATA_KEY
        )
        .is_err());
    }
}
