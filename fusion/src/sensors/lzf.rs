//! LZF decompression (Marc Lehmann's liblzf format), the codec of PCD `binary_compressed`.
//!
//! The stream is a sequence of chunks, each starting with a control byte `c`:
//! `c < 32` is a literal run of `c + 1` bytes that follow; otherwise `c >> 5` is the length
//! of a back reference (7 means "7 plus the next byte"), `(c & 31) << 8` plus the next byte
//! is the distance minus one, and `len + 2` bytes are copied from that far back in the
//! output (the copy may overlap what it writes). Decoding checks every bound: a truncated
//! or corrupt stream is an error with its input offset, never a panic.

/// Why an LZF stream could not be decoded; `at` is the offset in the compressed input.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[non_exhaustive]
pub enum LzfError {
    /// The input ends inside a chunk.
    #[error("compressed data ends inside a chunk at byte {at}")]
    Truncated {
        /// Offset of the chunk's control byte.
        at: usize,
    },
    /// A back reference points before the start of the output.
    #[error("back reference at byte {at} points {distance} bytes back, before the start of the output ({written} bytes written)")]
    BadReference {
        /// Offset of the chunk's control byte.
        at: usize,
        /// How far back it points.
        distance: usize,
        /// Bytes decoded so far.
        written: usize,
    },
    /// The output would grow past the declared size.
    #[error("chunk at byte {at} decodes past the declared {expected} bytes")]
    Overflow {
        /// Offset of the chunk's control byte.
        at: usize,
        /// The declared uncompressed size.
        expected: usize,
    },
    /// The input ended with fewer bytes decoded than declared.
    #[error("decoded {got} bytes, the header declares {expected}")]
    Short {
        /// Bytes decoded.
        got: usize,
        /// The declared uncompressed size.
        expected: usize,
    },
}

/// Decodes `input` into exactly `expected` bytes.
pub fn decompress(input: &[u8], expected: usize) -> Result<Vec<u8>, LzfError> {
    // a 3-byte chunk decodes to at most 264 bytes: a hostile `expected` allocates no more
    let mut out: Vec<u8> = Vec::with_capacity(expected.min(input.len().saturating_mul(88)));
    let mut ip = 0usize;
    while ip < input.len() {
        let at = ip;
        let ctrl = usize::from(input[ip]);
        ip += 1;
        if ctrl < 32 {
            let len = ctrl + 1;
            let lit = input.get(ip..ip + len).ok_or(LzfError::Truncated { at })?;
            if out.len() + len > expected {
                return Err(LzfError::Overflow { at, expected });
            }
            out.extend_from_slice(lit);
            ip += len;
            continue;
        }
        let mut len = ctrl >> 5;
        if len == 7 {
            len += usize::from(*input.get(ip).ok_or(LzfError::Truncated { at })?);
            ip += 1;
        }
        let low = usize::from(*input.get(ip).ok_or(LzfError::Truncated { at })?);
        ip += 1;
        let distance = ((ctrl & 0x1f) << 8) + low + 1;
        len += 2;
        let written = out.len();
        if distance > written {
            return Err(LzfError::BadReference {
                at,
                distance,
                written,
            });
        }
        if written + len > expected {
            return Err(LzfError::Overflow { at, expected });
        }
        let start = written - distance;
        if distance >= len {
            out.extend_from_within(start..start + len);
        } else {
            // overlapping copy: each byte may be one this chunk just wrote
            for k in 0..len {
                let b = out[start + k];
                out.push(b);
            }
        }
    }
    if out.len() != expected {
        return Err(LzfError::Short {
            got: out.len(),
            expected,
        });
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;

    #[test]
    fn literals_and_back_references_decode() {
        // "abc" as a literal, then a reference of 7 bytes, 3 back (overlapping): "abcabcabca"
        let s = [2, b'a', b'b', b'c', (5 << 5), 2];
        assert_eq!(decompress(&s, 10).unwrap(), b"abcabcabca");
        // a long reference: length byte 7 + extra
        let s = [0, b'z', (7 << 5), 3, 0];
        assert_eq!(decompress(&s, 13).unwrap(), vec![b'z'; 13]);
    }

    #[test]
    fn truncated_and_corrupt_streams_are_errors() {
        let s = [2, b'a', b'b', b'c', (5 << 5), 2];
        for cut in 0..s.len() {
            assert!(decompress(&s[..cut], 10).is_err(), "cut {cut}");
        }
        assert_eq!(
            decompress(&[0, b'a', (1 << 5), 4], 10).unwrap_err(),
            LzfError::BadReference {
                at: 2,
                distance: 5,
                written: 1
            }
        );
        assert!(matches!(
            decompress(&s, 9),
            Err(LzfError::Overflow { at: 4, .. })
        ));
        assert!(matches!(
            decompress(&[4, 1, 2], 5),
            Err(LzfError::Truncated { at: 0 })
        ));
    }

    #[test]
    fn random_streams_never_panic_nor_overrun() {
        let mut seed = 0x9e37_79b9_7f4a_7c15_u64;
        let mut next = || {
            seed ^= seed << 13;
            seed ^= seed >> 7;
            seed ^= seed << 17;
            seed
        };
        let mut valid = 0;
        for _ in 0..20_000 {
            let len = (next() % 64) as usize;
            let input: Vec<u8> = (0..len).map(|_| next() as u8).collect();
            // a stream that decodes whole reports its length as `Short`, and then decodes
            // to exactly that many bytes; any other stream is an error, never a panic
            match decompress(&input, 1 << 16) {
                Err(LzfError::Short { got, .. }) => {
                    assert_eq!(decompress(&input, got).unwrap().len(), got);
                    if got > 0 {
                        assert!(decompress(&input, got - 1).is_err());
                    }
                    valid += 1;
                }
                Err(_) => {}
                Ok(out) => panic!("{} bytes from {len}", out.len()),
            }
        }
        assert!(valid > 100, "{valid} valid streams");
    }
}
