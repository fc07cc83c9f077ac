//! Reading and writing `.npy` arrays: float32 or float64 (either byte order), C or Fortran order
//! (returned in C order), with errors that name the file.
//!
//! The reader is this module's own: a file is outside input, so its header is parsed with
//! bounds (at most [`MAX_HEADER_BYTES`] of header, [`MAX_AXES`] axes, nesting depth 8), its
//! shape's product is computed with checked arithmetic and bounded by [`MAX_VALUES`], and the
//! data the header declares must be exactly the bytes the file holds after it, all before
//! anything the size of the data is allocated. Writing goes through `npyz`.

use std::io::Read;
use std::path::Path;

use crate::error::KoopmanError;

/// The most values an array may hold: 2^31 (16 GiB once widened to `f64`).
pub const MAX_VALUES: usize = 1 << 31;
/// The longest header read (numpy writes under a kilobyte and itself refuses more than 10,000
/// bytes by default).
pub const MAX_HEADER_BYTES: usize = 1 << 16;
/// The most axes an array may have (numpy's own limit is 64).
pub const MAX_AXES: usize = 64;
/// How deeply the header's Python literal may nest (a dict holding a tuple is depth 2).
const MAX_DEPTH: usize = 8;

/// A numeric array as stored: its shape and its values in C (row-major) order, widened to
/// `f64`.
#[derive(Clone, Debug, PartialEq)]
pub struct Array {
    pub shape: Vec<usize>,
    pub data: Vec<f64>,
}

/// What a `.npy` header declares, checked against the bytes that follow it.
#[derive(Clone, Debug, PartialEq, Eq)]
struct Header {
    shape: Vec<usize>,
    /// 4 (float32) or 8 (float64).
    width: usize,
    big_endian: bool,
    fortran: bool,
    /// The product of `shape` (at most [`MAX_VALUES`]).
    values: usize,
}

impl Header {
    fn dtype(&self) -> &'static str {
        if self.width == 4 { "float32" } else { "float64" }
    }
}

/// A value of the header's Python literal.
#[derive(Debug)]
enum Py {
    Str(String),
    Int(Option<u64>),
    Bool(bool),
    None,
    Seq(Vec<Py>),
    Dict(Vec<(Py, Py)>),
}

/// A recursive-descent parser of the Python literals numpy writes as headers.
struct Literal<'a> {
    s: &'a [u8],
    at: usize,
}

impl Literal<'_> {
    fn skip_space(&mut self) {
        while self.s.get(self.at).is_some_and(|b| b.is_ascii_whitespace()) {
            self.at += 1;
        }
    }

    fn peek(&mut self) -> Option<u8> {
        self.skip_space();
        self.s.get(self.at).copied()
    }

    fn expect(&mut self, c: u8) -> Result<(), String> {
        match self.peek() {
            Some(b) if b == c => {
                self.at += 1;
                Ok(())
            }
            Some(b) => {
                Err(format!("expected `{}` at byte {} of the header, found `{}`", c as char, self.at, b as char))
            }
            None => Err(format!("expected `{}` at the end of the header", c as char)),
        }
    }

    fn value(&mut self, depth: usize) -> Result<Py, String> {
        if depth > MAX_DEPTH {
            return Err(format!("the header nests deeper than {MAX_DEPTH} levels"));
        }
        match self.peek() {
            None => Err("the header ends where a value was expected".into()),
            Some(q @ (b'\'' | b'"')) => {
                self.at += 1;
                let start = self.at;
                while self.s.get(self.at).is_some_and(|&b| b != q && b != b'\\') {
                    self.at += 1;
                }
                if self.s.get(self.at) != Some(&q) {
                    return Err("a string of the header is not closed (or holds an escape)".into());
                }
                let text = String::from_utf8_lossy(&self.s[start..self.at]).into_owned();
                self.at += 1;
                Ok(Py::Str(text))
            }
            Some(open @ (b'(' | b'[')) => {
                self.at += 1;
                let close = if open == b'(' { b')' } else { b']' };
                let mut items = Vec::new();
                loop {
                    if self.peek() == Some(close) {
                        self.at += 1;
                        return Ok(Py::Seq(items));
                    }
                    if items.len() >= MAX_AXES {
                        return Err(format!("a tuple or list of the header has more than {MAX_AXES} items"));
                    }
                    items.push(self.value(depth + 1)?);
                    if self.peek() == Some(b',') {
                        self.at += 1;
                    } else {
                        self.expect(close)?;
                        return Ok(Py::Seq(items));
                    }
                }
            }
            Some(b'{') => {
                self.at += 1;
                let mut items = Vec::new();
                loop {
                    if self.peek() == Some(b'}') {
                        self.at += 1;
                        return Ok(Py::Dict(items));
                    }
                    if items.len() >= MAX_AXES {
                        return Err(format!("the header's dict has more than {MAX_AXES} keys"));
                    }
                    let key = self.value(depth + 1)?;
                    self.expect(b':')?;
                    let value = self.value(depth + 1)?;
                    items.push((key, value));
                    if self.peek() == Some(b',') {
                        self.at += 1;
                    } else {
                        self.expect(b'}')?;
                        return Ok(Py::Dict(items));
                    }
                }
            }
            Some(b) if b.is_ascii_digit() => {
                let start = self.at;
                while self.s.get(self.at).is_some_and(u8::is_ascii_digit) {
                    self.at += 1;
                }
                let digits = std::str::from_utf8(&self.s[start..self.at]).unwrap_or("");
                // Python 2's numpy wrote long integers with an `L`.
                if self.s.get(self.at) == Some(&b'L') {
                    self.at += 1;
                }
                Ok(Py::Int(digits.parse().ok()))
            }
            Some(b'-') => Err(format!("a negative number at byte {} of the header", self.at)),
            Some(b) => {
                let start = self.at;
                while self.s.get(self.at).is_some_and(u8::is_ascii_alphanumeric) {
                    self.at += 1;
                }
                match &self.s[start..self.at] {
                    b"True" => Ok(Py::Bool(true)),
                    b"False" => Ok(Py::Bool(false)),
                    b"None" => Ok(Py::None),
                    [] => Err(format!("unexpected `{}` at byte {start} of the header", b as char)),
                    word => Err(format!(
                        "unexpected `{}` at byte {start} of the header",
                        String::from_utf8_lossy(&word[..word.len().min(32)])
                    )),
                }
            }
        }
    }
}

fn describe(v: &Py) -> String {
    match v {
        Py::Str(s) => format!("'{s}'"),
        Py::Int(Some(n)) => n.to_string(),
        Py::Int(None) => "a number too large".into(),
        Py::Bool(b) => if *b { "True" } else { "False" }.into(),
        Py::None => "None".into(),
        Py::Seq(_) => "a list".into(),
        Py::Dict(_) => "a dict".into(),
    }
}

/// Parses the header text (the dict) into a [`Header`] whose size is checked against
/// `data_bytes`, the bytes the file holds after the header.
fn parse_header(text: &[u8], data_bytes: u64) -> Result<Header, String> {
    let mut p = Literal { s: text, at: 0 };
    let Py::Dict(items) = p.value(0)? else {
        return Err("the header is not a Python dict".into());
    };
    if let Some(b) = p.peek() {
        return Err(format!("unexpected `{}` after the header's dict", b as char));
    }
    let (mut descr, mut fortran, mut shape) = (None, None, None);
    for (k, v) in items {
        let Py::Str(key) = k else {
            return Err(format!("the header has a key {} that is not a string", describe(&k)));
        };
        let slot = match key.as_str() {
            "descr" => &mut descr,
            "fortran_order" => &mut fortran,
            "shape" => &mut shape,
            _ => return Err(format!("the header has a key '{key}' (expected descr, fortran_order and shape only)")),
        };
        if slot.replace(v).is_some() {
            return Err(format!("the header gives '{key}' twice"));
        }
    }
    let missing = |key: &str| format!("the header has no '{key}'");
    let descr = match descr.ok_or_else(|| missing("descr"))? {
        Py::Str(s) => s,
        Py::Seq(_) | Py::Dict(_) => {
            return Err("expected float32 or float64 data, found a structured dtype".into());
        }
        other => return Err(format!("the header's 'descr' is {}, not a dtype string", describe(&other))),
    };
    let (width, big_endian) = match descr.as_str() {
        "<f4" => (4, false),
        "<f8" => (8, false),
        ">f4" => (4, true),
        ">f8" => (8, true),
        "=f4" => (4, cfg!(target_endian = "big")),
        "=f8" => (8, cfg!(target_endian = "big")),
        _ => return Err(format!("expected float32 or float64 data, found dtype {descr}")),
    };
    let fortran = match fortran.ok_or_else(|| missing("fortran_order"))? {
        Py::Bool(b) => b,
        other => return Err(format!("the header's 'fortran_order' is {}, not True or False", describe(&other))),
    };
    let shape = match shape.ok_or_else(|| missing("shape"))? {
        Py::Seq(items) => items
            .iter()
            .map(|v| match v {
                Py::Int(Some(n)) => usize::try_from(*n).map_err(|_| format!("axis length {n} is too large")),
                other => Err(format!("the header's 'shape' holds {}, not an axis length", describe(other))),
            })
            .collect::<Result<Vec<usize>, String>>()?,
        other => return Err(format!("the header's 'shape' is {}, not a tuple", describe(&other))),
    };
    let values =
        shape.iter().try_fold(1usize, |n, &d| n.checked_mul(d)).filter(|&n| n <= MAX_VALUES).ok_or_else(|| {
            format!("shape {shape:?} declares more than {MAX_VALUES} (2^31) values, the most an array may hold")
        })?;
    let expected = values as u64 * width as u64;
    if expected != data_bytes {
        let dtype = if width == 4 { "float32" } else { "float64" };
        return Err(if expected > data_bytes {
            format!(
                "truncated: shape {shape:?} of {dtype} needs {expected} bytes of data, but the file holds {data_bytes} after its header"
            )
        } else {
            format!(
                "shape {shape:?} of {dtype} needs {expected} bytes of data, but the file holds {data_bytes} after its header (trailing bytes: not one array)"
            )
        });
    }
    Ok(Header { shape, width, big_endian, fortran, values })
}

/// Reads the preamble and header of a `.npy` stream of `len` bytes in all; the stream is left
/// at the first data byte.
fn read_header(r: &mut impl Read, len: u64) -> Result<Header, String> {
    let mut pre = [0u8; 10];
    r.read_exact(&mut pre).map_err(|_| format!("not a .npy file: {len} bytes, too short for the .npy preamble"))?;
    if &pre[..6] != b"\x93NUMPY" {
        return Err("not a .npy file (no \\x93NUMPY magic at its start)".into());
    }
    let (header_len, pre_len) = match pre[6] {
        1 => (usize::from(u16::from_le_bytes([pre[8], pre[9]])), 10u64),
        2 | 3 => {
            let mut rest = [0u8; 2];
            r.read_exact(&mut rest).map_err(|_| "truncated: the file ends inside its preamble".to_owned())?;
            (u32::from_le_bytes([pre[8], pre[9], rest[0], rest[1]]) as usize, 12)
        }
        v => {
            return Err(format!(
                "not a .npy file this reader knows: format version {v}.{} (1, 2 and 3 are read)",
                pre[7]
            ));
        }
    };
    if header_len > MAX_HEADER_BYTES {
        return Err(format!("a header of {header_len} bytes, more than the {MAX_HEADER_BYTES} accepted"));
    }
    let data_start = pre_len + header_len as u64;
    if data_start > len {
        return Err(format!(
            "truncated: the preamble declares a header of {header_len} bytes, but the file has {len} bytes"
        ));
    }
    let mut text = vec![0u8; header_len];
    r.read_exact(&mut text).map_err(|e| format!("cannot read the header: {e}"))?;
    parse_header(&text, len - data_start)
}

/// The header of `path`, checked against its size.
fn open(path: &Path) -> Result<(std::io::BufReader<std::fs::File>, Header), KoopmanError> {
    let err = |e: std::io::Error| KoopmanError::data(path, format!("cannot read: {e}"));
    let file = std::fs::File::open(path).map_err(err)?;
    let len = file.metadata().map_err(err)?.len();
    let mut r = std::io::BufReader::new(file);
    let header = read_header(&mut r, len).map_err(|m| KoopmanError::data(path, m))?;
    Ok((r, header))
}

/// `data` of `shape` stored in Fortran (column-major) order, in C order.
fn fortran_to_c(shape: &[usize], data: Vec<f64>) -> Vec<f64> {
    if shape.len() < 2 || data.is_empty() {
        return data;
    }
    let mut out = vec![0.0; data.len()];
    let mut index = vec![0usize; shape.len()];
    for v in out.iter_mut() {
        // `index` runs in C order; its Fortran offset is sum_k index[k] prod_{j<k} shape[j].
        let mut offset = 0;
        let mut stride = 1;
        for (i, &n) in index.iter().zip(shape) {
            offset += i * stride;
            stride *= n;
        }
        *v = data[offset];
        for k in (0..shape.len()).rev() {
            index[k] += 1;
            if index[k] < shape[k] {
                break;
            }
            index[k] = 0;
        }
    }
    out
}

/// The shape of the array in `path`, reading its header only (checked against the file's size).
pub fn shape(path: &Path) -> Result<Vec<usize>, KoopmanError> {
    Ok(open(path)?.1.shape)
}

/// Reads a float32 or float64 array.
pub fn read(path: &Path) -> Result<Array, KoopmanError> {
    let (mut r, header) = open(path)?;
    read_data(&mut r, &header).map_err(|m| KoopmanError::data(path, m))
}

/// Reads an array from `bytes`, the whole content of a `.npy` file; `path` names it in errors.
pub fn parse(path: &Path, bytes: &[u8]) -> Result<Array, KoopmanError> {
    let mut r = bytes;
    let header = read_header(&mut r, bytes.len() as u64).map_err(|m| KoopmanError::data(path, m))?;
    read_data(&mut r, &header).map_err(|m| KoopmanError::data(path, m))
}

/// The data `header` declares (its size already checked against the stream's length).
fn read_data(r: &mut impl Read, header: &Header) -> Result<Array, String> {
    let w = header.width;
    let mut data = Vec::with_capacity(header.values);
    let mut buf = vec![0u8; (64 << 10) / w * w];
    let mut left = header.values * w;
    while left > 0 {
        let n = left.min(buf.len());
        r.read_exact(&mut buf[..n]).map_err(|e| format!("cannot read {} data: {e}", header.dtype()))?;
        let be = header.big_endian;
        if w == 4 {
            data.extend(buf[..n].chunks_exact(4).map(|c| {
                let b = [c[0], c[1], c[2], c[3]];
                f64::from(if be { f32::from_be_bytes(b) } else { f32::from_le_bytes(b) })
            }));
        } else {
            data.extend(buf[..n].chunks_exact(8).map(|c| {
                let b = [c[0], c[1], c[2], c[3], c[4], c[5], c[6], c[7]];
                if be { f64::from_be_bytes(b) } else { f64::from_le_bytes(b) }
            }));
        }
        left -= n;
    }
    let data = if header.fortran { fortran_to_c(&header.shape, data) } else { data };
    Ok(Array { shape: header.shape.clone(), data })
}

/// Writes `data` (C order) of `shape` as a float32 (`f32`) or float64 `.npy` file.
pub fn write(path: &Path, shape: &[usize], data: &[f64], f32: bool) -> Result<(), KoopmanError> {
    use npyz::WriterBuilder;
    let err = |e: std::io::Error| KoopmanError::data(path, format!("cannot write: {e}"));
    assert_eq!(shape.iter().product::<usize>(), data.len(), "the data fill the shape");
    let shape: Vec<u64> = shape.iter().map(|&d| d as u64).collect();
    let file = std::io::BufWriter::new(std::fs::File::create(path).map_err(err)?);
    if f32 {
        let mut w =
            npyz::WriteOptions::<f32>::new().default_dtype().shape(&shape).writer(file).begin_nd().map_err(err)?;
        w.extend(data.iter().map(|&v| v as f32)).map_err(err)?;
        w.finish().map_err(err)
    } else {
        let mut w =
            npyz::WriteOptions::<f64>::new().default_dtype().shape(&shape).writer(file).begin_nd().map_err(err)?;
        w.extend(data.iter().copied()).map_err(err)?;
        w.finish().map_err(err)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn reads_both_float_widths_and_rejects_others() {
        let tmp = tempfile::tempdir().unwrap();
        let dir = tmp.path();
        let vals = [1.5, -2.25, 3.0, 0.125, 7.0, 8.5];
        write(&dir.join("a.npy"), &[2, 3], &vals, true).unwrap();
        write(&dir.join("b.npy"), &[3, 2], &vals, false).unwrap();
        let a = read(&dir.join("a.npy")).unwrap();
        assert_eq!((a.shape.as_slice(), a.data.as_slice()), (&[2, 3][..], &vals[..]));
        let b = read(&dir.join("b.npy")).unwrap();
        assert_eq!((b.shape.as_slice(), b.data.as_slice()), (&[3, 2][..], &vals[..]));
        assert_eq!(shape(&dir.join("b.npy")).unwrap(), [3, 2]);
        {
            use npyz::WriterBuilder;
            let file = std::fs::File::create(dir.join("i.npy")).unwrap();
            let mut w = npyz::WriteOptions::<i32>::new().default_dtype().shape(&[2]).writer(file).begin_nd().unwrap();
            w.extend([1i32, 2]).unwrap();
            w.finish().unwrap();
        }
        let err = read(&dir.join("i.npy")).unwrap_err().to_string();
        assert!(err.contains("i.npy") && err.contains("float32 or float64"), "{err}");
        std::fs::write(dir.join("x.npy"), b"not numpy").unwrap();
        let err = read(&dir.join("x.npy")).unwrap_err().to_string();
        assert!(err.contains("not a .npy"), "{err}");
        let err = read(&dir.join("missing.npy")).unwrap_err().to_string();
        assert!(err.contains("missing.npy") && err.contains("cannot read"), "{err}");
    }

    /// A version 1.0 `.npy` file with `header` (the dict) and `data` after it.
    fn npy(header: &str, data: &[u8]) -> Vec<u8> {
        let mut b = b"\x93NUMPY\x01\x00".to_vec();
        b.extend_from_slice(&(header.len() as u16).to_le_bytes());
        b.extend_from_slice(header.as_bytes());
        b.extend_from_slice(data);
        b
    }

    fn err(bytes: &[u8]) -> String {
        parse(Path::new("dir/train.npy"), bytes).unwrap_err().to_string()
    }

    #[test]
    fn shapes_that_overflow_or_do_not_match_the_data_are_refused() {
        let f32s = |v: &[f32]| v.iter().flat_map(|x| x.to_le_bytes()).collect::<Vec<u8>>();
        let data = f32s(&[0.5; 72]);
        // 2^62 x 2^62 x 24 overflows; (2^62 + 1) x 3 x 24 wraps to 72 in 64 bits.
        for shape in ["(4611686018427387904, 4611686018427387904, 24)", "(4611686018427387905, 3, 24)"] {
            let e = err(&npy(&format!("{{'descr': '<f4', 'fortran_order': False, 'shape': {shape}, }}\n"), &data));
            assert!(e.starts_with("dir/train.npy: ") && e.contains("more than 2147483648 (2^31) values"), "{e}");
            assert!(e.contains("4611686018427387904") || e.contains("4611686018427387905"), "{e}");
        }
        // Within the bound, but not the bytes present: truncated, or trailing bytes.
        let e = err(&npy("{'descr': '<f4', 'fortran_order': False, 'shape': (2, 3, 24), }", &data));
        assert!(e.contains("truncated") && e.contains("576 bytes") && e.contains("holds 288"), "{e}");
        let e = err(&npy("{'descr': '<f4', 'fortran_order': False, 'shape': (2, 3, 6), }", &data));
        assert!(e.contains("144 bytes") && e.contains("trailing"), "{e}");
        let e = err(&npy("{'descr': '<f4', 'fortran_order': False, 'shape': (500000000, 3), }", &data));
        assert!(e.contains("truncated") && e.contains("6000000000 bytes"), "{e}");
        // The exact size reads; so does a big-endian float64 array, and a Python 2 `L` suffix.
        let ok = parse(Path::new("a.npy"), &npy("{'descr': '<f4', 'fortran_order': False, 'shape': (3, 24), }", &data));
        assert_eq!(ok.unwrap().shape, [3, 24]);
        let be: Vec<u8> = [1.5f64, -2.0].iter().flat_map(|x| x.to_be_bytes()).collect();
        let a =
            parse(Path::new("a.npy"), &npy("{\"descr\": \">f8\", \"fortran_order\": False, \"shape\": (2L,)}", &be))
                .unwrap();
        assert_eq!((a.shape, a.data), (vec![2], vec![1.5, -2.0]));
        let scalar =
            parse(Path::new("a.npy"), &npy("{'descr': '<f8', 'fortran_order': True, 'shape': ()}", &be[..8])).unwrap();
        assert_eq!((scalar.shape.len(), scalar.data.len()), (0, 1));
    }

    #[test]
    fn malformed_headers_say_what_is_wrong() {
        let cases: [(&[u8], &str); 14] = [
            (b"", "too short"),
            (b"\x93NUMPX\x01\x00\x10\x00", "magic"),
            (b"\x93NUMPY\x07\x00\x10\x00", "format version 7.0"),
            (b"\x93NUMPY\x02\x00\xff\xff\xff\x7f", "more than the 65536"),
            (b"\x93NUMPY\x01\x00\x40\x00{'descr'", "the file has 18 bytes"),
            (&npy("{'descr': '<f4', 'fortran_order': False}", &[]), "no 'shape'"),
            (&npy("{'descr': '<i8', 'fortran_order': False, 'shape': (1,)}", &[0; 8]), "found dtype <i8"),
            (&npy("{'descr': [('a', '<f4')], 'fortran_order': False, 'shape': (1,)}", &[0; 4]), "structured dtype"),
            (&npy("{'descr': '<f4', 'fortran_order': 0, 'shape': (1,)}", &[0; 4]), "not True or False"),
            (&npy("{'descr': '<f4', 'fortran_order': False, 'shape': (-1,)}", &[0; 4]), "negative"),
            (
                &npy("{'descr': '<f4', 'fortran_order': False, 'shape': (99999999999999999999999,)}", &[0; 4]),
                "too large",
            ),
            (&npy("{'descr': '<f4', 'fortran_order': False, 'shape': (1,), 'x': 1}", &[0; 4]), "key 'x'"),
            (&npy("{'descr': '<f4', 'descr': '<f4', 'fortran_order': False, 'shape': (1,)}", &[0; 4]), "twice"),
            (&npy(&format!("{}{}", "(".repeat(5000), ")".repeat(5000)), &[]), "nests deeper than 8"),
        ];
        for (bytes, says) in cases {
            let e = err(bytes);
            assert!(e.starts_with("dir/train.npy: ") && e.contains(says), "`{e}` does not say `{says}`");
        }
    }

    #[test]
    fn fortran_order_arrays_come_back_in_c_order() {
        use npyz::WriterBuilder;
        let tmp = tempfile::tempdir().unwrap();
        let path = tmp.path().join("f.npy");
        // The 2 x 3 x 2 array a[i][j][k] = 100 i + 10 j + k, written column-major.
        let (n0, n1, n2) = (2, 3, 2);
        let mut fortran = Vec::new();
        for k in 0..n2 {
            for j in 0..n1 {
                for i in 0..n0 {
                    fortran.push((100 * i + 10 * j + k) as f64);
                }
            }
        }
        let file = std::fs::File::create(&path).unwrap();
        let mut w = npyz::WriteOptions::<f64>::new()
            .default_dtype()
            .order(npyz::Order::Fortran)
            .shape(&[n0 as u64, n1 as u64, n2 as u64])
            .writer(file)
            .begin_nd()
            .unwrap();
        w.extend(fortran).unwrap();
        w.finish().unwrap();
        let a = read(&path).unwrap();
        let c: Vec<f64> = (0..n0)
            .flat_map(|i| (0..n1).flat_map(move |j| (0..n2).map(move |k| (100 * i + 10 * j + k) as f64)))
            .collect();
        assert_eq!(a.shape, [2, 3, 2]);
        assert_eq!(a.data, c);
    }
}
