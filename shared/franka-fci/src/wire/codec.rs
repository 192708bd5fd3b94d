//! Little-endian field-by-field reading and writing of the packed (`#pragma pack(1)`) structs.

use super::WireError;

/// Reads one message whose total length was checked up front; every read names its field so a
/// layout bug surfaces as an error saying where, not as a panic.
pub(crate) struct ByteReader<'a> {
    bytes: &'a [u8],
    pos: usize,
    message: &'static str,
}

impl<'a> ByteReader<'a> {
    /// Fails unless `bytes` is exactly `expected_len` long (libfranka rejects any other size too).
    pub(crate) fn exact(
        message: &'static str,
        bytes: &'a [u8],
        expected_len: usize,
    ) -> Result<Self, WireError> {
        if bytes.len() != expected_len {
            return Err(WireError::WrongLength {
                message,
                expected: expected_len,
                actual: bytes.len(),
            });
        }
        Ok(Self {
            bytes,
            pos: 0,
            message,
        })
    }

    pub(crate) fn position(&self) -> usize {
        self.pos
    }

    fn take<const N: usize>(&mut self, field: &'static str) -> Result<[u8; N], WireError> {
        let end = self.pos + N;
        let slice = self.bytes.get(self.pos..end).ok_or(WireError::Truncated {
            message: self.message,
            field,
            offset: self.pos,
        })?;
        let mut out = [0u8; N];
        out.copy_from_slice(slice);
        self.pos = end;
        Ok(out)
    }

    pub(crate) fn u8(&mut self, field: &'static str) -> Result<u8, WireError> {
        Ok(self.take::<1>(field)?[0])
    }

    pub(crate) fn u16(&mut self, field: &'static str) -> Result<u16, WireError> {
        Ok(u16::from_le_bytes(self.take(field)?))
    }

    pub(crate) fn u32(&mut self, field: &'static str) -> Result<u32, WireError> {
        Ok(u32::from_le_bytes(self.take(field)?))
    }

    pub(crate) fn u64(&mut self, field: &'static str) -> Result<u64, WireError> {
        Ok(u64::from_le_bytes(self.take(field)?))
    }

    pub(crate) fn f64(&mut self, field: &'static str) -> Result<f64, WireError> {
        Ok(f64::from_le_bytes(self.take(field)?))
    }

    /// A C++ `bool` is one byte, 0 or 1; anything else is not a bool libfranka could have sent.
    pub(crate) fn bool(&mut self, field: &'static str) -> Result<bool, WireError> {
        match self.u8(field)? {
            0 => Ok(false),
            1 => Ok(true),
            value => Err(WireError::InvalidBool {
                message: self.message,
                field,
                value,
            }),
        }
    }

    pub(crate) fn f64_array<const N: usize>(
        &mut self,
        field: &'static str,
    ) -> Result<[f64; N], WireError> {
        let mut out = [0.0; N];
        for value in &mut out {
            *value = self.f64(field)?;
        }
        Ok(out)
    }

    pub(crate) fn bool_array<const N: usize>(
        &mut self,
        field: &'static str,
    ) -> Result<[bool; N], WireError> {
        let mut out = [false; N];
        for value in &mut out {
            *value = self.bool(field)?;
        }
        Ok(out)
    }

    /// Maps a raw enum value through `from_wire`, naming the field when it is out of range.
    pub(crate) fn enum_u8<T>(
        &mut self,
        field: &'static str,
        from_wire: fn(u8) -> Option<T>,
    ) -> Result<T, WireError> {
        let raw = self.u8(field)?;
        from_wire(raw).ok_or(WireError::InvalidEnum {
            message: self.message,
            field,
            value: u32::from(raw),
        })
    }

    pub(crate) fn enum_u32<T>(
        &mut self,
        field: &'static str,
        from_wire: fn(u32) -> Option<T>,
    ) -> Result<T, WireError> {
        let raw = self.u32(field)?;
        from_wire(raw).ok_or(WireError::InvalidEnum {
            message: self.message,
            field,
            value: raw,
        })
    }
}

/// Writes into a buffer sized by the message's size constant. Writing past the end means the
/// size constant and the field list disagree: a bug in this crate, so slice indexing panics.
pub(crate) struct ByteWriter<'a> {
    out: &'a mut [u8],
    pos: usize,
}

impl<'a> ByteWriter<'a> {
    pub(crate) fn new(out: &'a mut [u8]) -> Self {
        Self { out, pos: 0 }
    }

    pub(crate) fn position(&self) -> usize {
        self.pos
    }

    fn put(&mut self, bytes: &[u8]) {
        let end = self.pos + bytes.len();
        self.out[self.pos..end].copy_from_slice(bytes);
        self.pos = end;
    }

    pub(crate) fn u8(&mut self, value: u8) {
        self.put(&[value]);
    }

    pub(crate) fn u16(&mut self, value: u16) {
        self.put(&value.to_le_bytes());
    }

    pub(crate) fn u32(&mut self, value: u32) {
        self.put(&value.to_le_bytes());
    }

    pub(crate) fn u64(&mut self, value: u64) {
        self.put(&value.to_le_bytes());
    }

    pub(crate) fn f64(&mut self, value: f64) {
        self.put(&value.to_le_bytes());
    }

    pub(crate) fn bool(&mut self, value: bool) {
        self.u8(u8::from(value));
    }

    pub(crate) fn f64_array(&mut self, values: &[f64]) {
        for &value in values {
            self.f64(value);
        }
    }

    pub(crate) fn bool_array(&mut self, values: &[bool]) {
        for &value in values {
            self.bool(value);
        }
    }
}

/// Defines a protocol enum with its exact wire discriminants and checked conversion from raw.
macro_rules! wire_enum {
    ($(#[$meta:meta])* $name:ident : $repr:ty { $($(#[$vmeta:meta])* $variant:ident = $value:expr),+ $(,)? }) => {
        $(#[$meta])*
        #[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
        #[repr($repr)]
        pub enum $name {
            $($(#[$vmeta])* $variant = $value),+
        }

        impl $name {
            /// The raw value on the wire.
            pub const fn to_wire(self) -> $repr {
                self as $repr
            }

            /// `None` for a value this protocol version does not define.
            pub const fn from_wire(raw: $repr) -> Option<Self> {
                match raw {
                    $($value => Some(Self::$variant),)+
                    _ => None,
                }
            }
        }
    };
}
pub(crate) use wire_enum;
