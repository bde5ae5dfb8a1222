//! What the text formats share: the byte-order mark, binary-data detection, numbers, and a
//! cursor over whitespace-separated words that knows its line for messages.

use super::{bad, Parsed};

/// `data` without a leading UTF-8 byte-order mark (some Windows tools write one).
pub(crate) fn strip_bom(data: &[u8]) -> &[u8] {
    data.strip_prefix(b"\xEF\xBB\xBF").unwrap_or(data)
}

/// Refuse text that holds a NUL byte: binary data given a text format's name.
pub(crate) fn check_text(data: &[u8], format: &str) -> Parsed<()> {
    if let Some(at) = data.iter().position(|&b| b == 0) {
        return bad(format!(
            "holds binary data (a NUL byte at offset {at}), so it is not a text {format} file; export it again as {format}"
        ));
    }
    Ok(())
}

/// The 1-based line number of byte offset `at`, for messages.
pub(crate) fn line_of(data: &[u8], at: usize) -> usize {
    1 + data[..at.min(data.len())].iter().filter(|&&b| b == b'\n').count()
}

/// A word as a float, as numpy would read it (correctly rounded); `None` if it is not one.
#[inline]
pub(crate) fn float(word: &[u8]) -> Option<f64> {
    // SAFETY-free fast path: every byte of a number is ASCII, so reject anything else first.
    if word.is_empty() || !word.is_ascii() {
        return None;
    }
    std::str::from_utf8(word).ok()?.parse().ok()
}

/// A word as a signed decimal integer; `None` if it is not one or does not fit in i64.
#[inline]
pub(crate) fn integer(word: &[u8]) -> Option<i64> {
    let (negative, digits) = match word.first()? {
        b'-' => (true, &word[1..]),
        b'+' => (false, &word[1..]),
        _ => (false, word),
    };
    if digits.is_empty() || digits.len() > 18 {
        // 18 digits always fit; longer ones (leading zeros aside) rarely do, so let std decide.
        return std::str::from_utf8(word).ok()?.trim_start_matches('+').parse().ok();
    }
    let mut value: i64 = 0;
    for &d in digits {
        if !d.is_ascii_digit() {
            return None;
        }
        value = value * 10 + i64::from(d - b'0');
    }
    Some(if negative { -value } else { value })
}

/// A word as a count (a non-negative integer that fits in u64).
pub(crate) fn count(word: &[u8]) -> Option<u64> {
    if word.first() == Some(&b'-') {
        return None;
    }
    std::str::from_utf8(word).ok()?.trim_start_matches('+').parse().ok()
}

/// A word for a message: at most 40 characters, lossily decoded.
pub(crate) fn show(word: &[u8]) -> String {
    let text = String::from_utf8_lossy(&word[..word.len().min(40)]).into_owned();
    if word.len() > 40 {
        text + "..."
    } else {
        text
    }
}

/// Whitespace-separated words, skipping `#` comments to the end of their line when
/// `comments` is set.
pub(crate) struct Words<'a> {
    pub(crate) data: &'a [u8],
    pub(crate) at: usize,
    comments: bool,
}

impl<'a> Words<'a> {
    pub(crate) fn new(data: &'a [u8], at: usize, comments: bool) -> Self {
        Words { data, at, comments }
    }

    /// The next word, or `None` at the end of the data.
    #[inline]
    pub(crate) fn next_word(&mut self) -> Option<&'a [u8]> {
        let data = self.data;
        let mut i = self.at;
        loop {
            while i < data.len() && data[i].is_ascii_whitespace() {
                i += 1;
            }
            if self.comments && i < data.len() && data[i] == b'#' {
                while i < data.len() && data[i] != b'\n' {
                    i += 1;
                }
                continue;
            }
            break;
        }
        if i >= data.len() {
            self.at = i;
            return None;
        }
        let start = i;
        while i < data.len() && !data[i].is_ascii_whitespace() && !(self.comments && data[i] == b'#') {
            i += 1;
        }
        self.at = i;
        Some(&data[start..i])
    }

    /// The line the cursor is on, for messages.
    pub(crate) fn line(&self) -> usize {
        line_of(self.data, self.at)
    }

    /// The next word as a float, or a message naming `what` and the line.
    #[inline]
    pub(crate) fn float(&mut self, what: impl Fn() -> String) -> Parsed<Option<f64>> {
        match self.next_word() {
            None => Ok(None),
            Some(word) => match float(word) {
                Some(value) => Ok(Some(value)),
                None => bad(format!("{} on line {} is {:?}, not a number; repair the file", what(), self.line(), show(word))),
            },
        }
    }

    /// The next word as an integer, or a message naming `what` and the line.
    #[inline]
    pub(crate) fn integer(&mut self, what: impl Fn() -> String) -> Parsed<Option<i64>> {
        match self.next_word() {
            None => Ok(None),
            Some(word) => match integer(word) {
                Some(value) => Ok(Some(value)),
                None => bad(format!("{} on line {} is {:?}, not an integer; repair the file", what(), self.line(), show(word))),
            },
        }
    }
}

/// Lines of `data` with their byte offsets, `#` comments cut off, `\r` removed, and lines
/// ending in a backslash joined to the next (OBJ's line continuation).
pub(crate) struct Lines<'a> {
    data: &'a [u8],
    at: usize,
    joined: Vec<u8>,
}

impl<'a> Lines<'a> {
    pub(crate) fn new(data: &'a [u8], at: usize) -> Self {
        Lines { data, at, joined: Vec::new() }
    }

    fn raw_line(&mut self) -> Option<(usize, &'a [u8])> {
        if self.at >= self.data.len() {
            return None;
        }
        let start = self.at;
        let end = self.data[start..].iter().position(|&b| b == b'\n').map_or(self.data.len(), |p| start + p);
        self.at = end + 1;
        let mut line = &self.data[start..end];
        if let Some(stripped) = line.strip_suffix(b"\r") {
            line = stripped;
        }
        Some((start, line))
    }

    /// The next line and the offset where it starts; the line borrows either the data or,
    /// for a continued line, the cursor's own buffer.
    pub(crate) fn next_line(&mut self) -> Option<(usize, &[u8])> {
        let (start, line) = self.raw_line()?;
        if !line.ends_with(b"\\") {
            return Some((start, cut_comment(line)));
        }
        self.joined.clear();
        self.joined.extend_from_slice(&line[..line.len() - 1]);
        while let Some((_, next)) = self.raw_line() {
            if let Some(more) = next.strip_suffix(b"\\") {
                self.joined.push(b' ');
                self.joined.extend_from_slice(more);
            } else {
                self.joined.push(b' ');
                self.joined.extend_from_slice(next);
                break;
            }
        }
        Some((start, cut_comment(&self.joined)))
    }
}

fn cut_comment(line: &[u8]) -> &[u8] {
    match line.iter().position(|&b| b == b'#') {
        Some(p) => &line[..p],
        None => line,
    }
}

/// Split a line into its whitespace-separated words.
#[inline]
pub(crate) fn words(line: &[u8]) -> impl Iterator<Item = &[u8]> {
    line.split(|b| b.is_ascii_whitespace()).filter(|w| !w.is_empty())
}
