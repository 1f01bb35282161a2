//! H.264 NAL unit framing: MP4 stores each access unit as length-prefixed NAL units (AVCC, ISO
//! 14496-15) with the parameter sets in the `avcC` box; OpenH264 reads and writes the Annex B
//! byte stream, where each NAL unit follows a `00 00 00 01` start code.

/// The Annex B start code.
const START_CODE: [u8; 4] = [0, 0, 0, 1];

/// NAL unit types (H.264 table 7-1) that the MP4 side treats specially.
pub(crate) const NAL_SPS: u8 = 7;
/// A picture parameter set.
pub(crate) const NAL_PPS: u8 = 8;

/// The type of a NAL unit (its first byte's low five bits).
pub(crate) fn nal_type(nal: &[u8]) -> Option<u8> {
    nal.first().map(|b| b & 0x1f)
}

/// Append `nal` to an Annex B stream.
pub(crate) fn push_annex_b(out: &mut Vec<u8>, nal: &[u8]) {
    out.extend_from_slice(&START_CODE);
    out.extend_from_slice(nal);
}

/// Append the NAL units of one AVCC sample (each prefixed by its length in `length_size` bytes,
/// 1, 2 or 4) to an Annex B stream; an error says where the sample's framing breaks.
pub(crate) fn avcc_to_annex_b(
    sample: &[u8],
    length_size: usize,
    out: &mut Vec<u8>,
) -> Result<(), String> {
    let mut rest = sample;
    while !rest.is_empty() {
        if rest.len() < length_size {
            return Err(format!(
                "{} bytes left where a {length_size}-byte NAL length is due",
                rest.len()
            ));
        }
        let (len, tail) = rest.split_at(length_size);
        let len = len.iter().fold(0usize, |n, &b| (n << 8) | usize::from(b));
        if len > tail.len() {
            return Err(format!(
                "a NAL unit of {len} bytes in the {} bytes left",
                tail.len()
            ));
        }
        let (nal, tail) = tail.split_at(len);
        if !nal.is_empty() {
            push_annex_b(out, nal);
        }
        rest = tail;
    }
    Ok(())
}

/// One access unit of an Annex B stream as AVCC (4-byte lengths), with the parameter sets left
/// out and returned beside it (MP4 keeps them in the `avcC` box).
pub(crate) fn annex_b_to_avcc(stream: &[u8]) -> (Vec<u8>, Vec<Vec<u8>>, Vec<Vec<u8>>) {
    let (mut sample, mut sps, mut pps) = (Vec::new(), Vec::new(), Vec::new());
    for nal in annex_b_units(stream) {
        match nal_type(nal) {
            None => {}
            Some(NAL_SPS) => sps.push(nal.to_vec()),
            Some(NAL_PPS) => pps.push(nal.to_vec()),
            Some(_) => {
                let len = u32::try_from(nal.len()).expect("a NAL unit under 4 GiB");
                sample.extend_from_slice(&len.to_be_bytes());
                sample.extend_from_slice(nal);
            }
        }
    }
    (sample, sps, pps)
}

/// The NAL units of an Annex B stream: what lies between `00 00 01` start codes, without the
/// zero bytes before each code (a four-byte code's first zero, or trailing padding; a NAL unit
/// never ends in a zero byte, its last byte holds the stop bit).
fn annex_b_units(stream: &[u8]) -> impl Iterator<Item = &[u8]> {
    let mut starts = Vec::new();
    let mut i = 0;
    while i + 3 <= stream.len() {
        if stream[i..i + 3] == [0, 0, 1] {
            starts.push(i + 3);
            i += 3;
        } else {
            i += 1;
        }
    }
    let ends: Vec<usize> = starts
        .iter()
        .skip(1)
        .map(|s| s - 3)
        .chain([stream.len()])
        .collect();
    starts.into_iter().zip(ends).map(move |(s, e)| {
        let unit = &stream[s..e];
        let keep = unit.len() - unit.iter().rev().take_while(|&&b| b == 0).count();
        &unit[..keep]
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn avcc_and_annex_b_convert_both_ways() {
        let sps = [0x67, 1, 2, 3];
        let pps = [0x68, 4];
        let idr = [0x65, 9, 9, 0, 0, 7];
        let mut annex_b = Vec::new();
        for nal in [&sps[..], &pps, &idr] {
            push_annex_b(&mut annex_b, nal);
        }
        let (sample, s, p) = annex_b_to_avcc(&annex_b);
        assert_eq!((s, p), (vec![sps.to_vec()], vec![pps.to_vec()]));
        assert_eq!(sample, [&[0, 0, 0, 6][..], &idr].concat());
        let mut back = Vec::new();
        avcc_to_annex_b(&sample, 4, &mut back).unwrap();
        assert_eq!(back, [&START_CODE[..], &idr].concat());
        // Two-byte lengths, as some cameras write them.
        let mut short = Vec::new();
        avcc_to_annex_b(&[0, 2, 0x41, 5, 0, 1, 0x41], 2, &mut short).unwrap();
        assert_eq!(short, [0, 0, 0, 1, 0x41, 5, 0, 0, 0, 1, 0x41]);
    }

    #[test]
    fn a_broken_sample_is_an_error_not_a_panic() {
        let mut out = Vec::new();
        let err = avcc_to_annex_b(&[0, 0, 0, 9, 0x65, 1], 4, &mut out).unwrap_err();
        assert!(err.contains("9 bytes in the 2"), "{err}");
        let err = avcc_to_annex_b(&[0, 0, 0, 1, 0x65, 0, 0], 4, &mut out).unwrap_err();
        assert!(err.contains("2 bytes left"), "{err}");
    }
}
