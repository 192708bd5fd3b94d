//! A 3x5 bitmap font for the digits drawn into test frames, so a person looking at a frame (or
//! a test reading it) can tell which frame it is.

const DIGITS: [[u8; 5]; 10] = [
    [0b111, 0b101, 0b101, 0b101, 0b111],
    [0b010, 0b110, 0b010, 0b010, 0b111],
    [0b111, 0b001, 0b111, 0b100, 0b111],
    [0b111, 0b001, 0b111, 0b001, 0b111],
    [0b101, 0b101, 0b111, 0b001, 0b001],
    [0b111, 0b100, 0b111, 0b001, 0b111],
    [0b111, 0b100, 0b111, 0b101, 0b111],
    [0b111, 0b001, 0b010, 0b010, 0b010],
    [0b111, 0b101, 0b111, 0b101, 0b111],
    [0b111, 0b101, 0b111, 0b001, 0b111],
];

pub const GLYPH_W: usize = 3;
pub const GLYPH_H: usize = 5;

/// True where digit `d` (0-9) has ink at glyph cell (`col`, `row`).
pub fn ink(d: u8, col: usize, row: usize) -> bool {
    DIGITS[d as usize % 10][row] >> (GLYPH_W - 1 - col) & 1 == 1
}

/// The decimal digits of `n`, most significant first, into `buf`; returns how many.
pub fn digits(mut n: u64, buf: &mut [u8; 20]) -> usize {
    let mut len = 0;
    loop {
        buf[len] = (n % 10) as u8;
        len += 1;
        n /= 10;
        if n == 0 {
            break;
        }
    }
    buf[..len].reverse();
    len
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn digits_of_numbers() {
        let mut buf = [0; 20];
        let n = digits(4072, &mut buf);
        assert_eq!(&buf[..n], &[4, 0, 7, 2]);
        assert_eq!(digits(0, &mut buf), 1);
        assert_eq!(digits(u64::MAX, &mut buf), 20);
    }

    #[test]
    fn one_is_thin_and_eight_is_full() {
        assert!(ink(8, 0, 1) && ink(8, 2, 1) && ink(8, 1, 2));
        assert!(!ink(1, 0, 0) && ink(1, 1, 0));
    }
}
