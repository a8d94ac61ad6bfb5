//! A short inline text, so a cause with a message stays `Copy` and allocation-free.

/// Up to 95 bytes of UTF-8, truncated at a character boundary.
#[derive(Clone, Copy, PartialEq, Eq)]
pub struct ShortText {
    len: u8,
    bytes: [u8; 95],
}

impl ShortText {
    /// `s`, truncated to fit.
    pub fn new(s: &str) -> Self {
        let mut n = s.len().min(95);
        while !s.is_char_boundary(n) {
            n -= 1;
        }
        let mut bytes = [0u8; 95];
        bytes[..n].copy_from_slice(&s.as_bytes()[..n]);
        Self {
            len: n as u8,
            bytes,
        }
    }

    /// The text.
    pub fn as_str(&self) -> &str {
        std::str::from_utf8(&self.bytes[..usize::from(self.len)]).unwrap_or("")
    }
}

impl std::fmt::Write for ShortText {
    /// Appends, truncating at a character boundary when full.
    fn write_str(&mut self, s: &str) -> std::fmt::Result {
        let len = usize::from(self.len);
        let mut n = s.len().min(self.bytes.len() - len);
        while !s.is_char_boundary(n) {
            n -= 1;
        }
        self.bytes[len..len + n].copy_from_slice(&s.as_bytes()[..n]);
        self.len = (len + n) as u8;
        Ok(())
    }
}

impl std::fmt::Debug for ShortText {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{:?}", self.as_str())
    }
}

impl std::fmt::Display for ShortText {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.as_str())
    }
}
