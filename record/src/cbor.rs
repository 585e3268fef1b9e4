//! CBOR (RFC 8949) by hand for `/starling/input`, the message of every tick: what
//! `serde` + `ciborium` write for a [`TickInput`] (the same map, keys and order), each
//! float in its shortest exact form, in a tenth of the time; a scene's worth of ticks go
//! in one message, an array of them.
//! `the_tick_input_cbor_is_what_serde_writes` checks it against ciborium's decoder.

use super::{StateRec, TickInput};

fn head(b: &mut Vec<u8>, major: u8, n: u64) {
    let m = major << 5;
    match n {
        0..=23 => b.push(m | n as u8),
        24..=0xFF => b.extend_from_slice(&[m | 24, n as u8]),
        0x100..=0xFFFF => {
            b.push(m | 25);
            b.extend_from_slice(&(n as u16).to_be_bytes());
        }
        0x1_0000..=0xFFFF_FFFF => {
            b.push(m | 26);
            b.extend_from_slice(&(n as u32).to_be_bytes());
        }
        _ => {
            b.push(m | 27);
            b.extend_from_slice(&n.to_be_bytes());
        }
    }
}

fn text(b: &mut Vec<u8>, s: &str) {
    head(b, 3, s.len() as u64);
    b.extend_from_slice(s.as_bytes());
}

/// A float in its shortest exact form (RFC 8949's preferred serialization): a
/// half-precision zero, a single-precision float where that is exact (a policy's
/// f32 actions, MAVLink's f32 states), else a double. Every form decodes to the
/// same f64, bit for bit.
fn float(b: &mut Vec<u8>, x: f64) {
    let f = x as f32;
    if x == 0.0 {
        b.extend_from_slice(&[0xF9, if x.is_sign_negative() { 0x80 } else { 0 }, 0]);
    } else if f64::from(f).to_bits() == x.to_bits() {
        b.push(0xFA);
        b.extend_from_slice(&f.to_be_bytes());
    } else {
        b.push(0xFB);
        b.extend_from_slice(&x.to_be_bytes());
    }
}

fn f64s(b: &mut Vec<u8>, xs: &[f64]) {
    head(b, 4, xs.len() as u64);
    for &x in xs {
        float(b, x);
    }
}

fn uints(b: &mut Vec<u8>, xs: &[usize]) {
    head(b, 4, xs.len() as u64);
    for &x in xs {
        head(b, 0, x as u64);
    }
}

fn state(b: &mut Vec<u8>, s: &StateRec) {
    head(b, 5, 5);
    for (k, v) in [
        ("p", &s.p[..]),
        ("v", &s.v[..]),
        ("q", &s.q[..]),
        ("w", &s.w[..]),
        ("r", &s.r[..]),
    ] {
        text(b, k);
        f64s(b, v);
    }
}

/// An array of `n` items already written.
pub(super) fn array(n: u64, items: &[u8]) -> Vec<u8> {
    let mut b = Vec::with_capacity(9 + items.len());
    head(&mut b, 4, n);
    b.extend_from_slice(items);
    b
}

#[cfg(test)]
pub(super) fn tick_input(t: &TickInput) -> Vec<u8> {
    let mut b = Vec::new();
    put_tick_input(&mut b, t);
    b
}

pub(super) fn put_tick_input(b: &mut Vec<u8>, t: &TickInput) {
    let n = t.states.as_ref().map_or(0, Vec::len) + t.actions.as_ref().map_or(0, Vec::len);
    b.reserve(64 + 30 * n);
    let fields = 3
        + u64::from(!t.landed.is_empty())
        + u64::from(t.states.is_some())
        + u64::from(t.actions.is_some());
    head(b, 5, fields);
    text(b, "episode");
    head(b, 0, t.episode as u64);
    text(b, "tick");
    head(b, 0, t.tick);
    text(b, "failsafe");
    uints(b, t.failsafe);
    if !t.landed.is_empty() {
        text(b, "landed");
        uints(b, t.landed);
    }
    if let Some(states) = &t.states {
        text(b, "states");
        head(b, 4, states.len() as u64);
        for s in states {
            match s {
                Some(s) => state(b, s),
                None => b.push(0xF6),
            }
        }
    }
    if let Some(actions) = &t.actions {
        text(b, "actions");
        head(b, 4, actions.len() as u64);
        for a in actions {
            match a {
                Some(a) => f64s(b, a),
                None => b.push(0xF6),
            }
        }
    }
}
