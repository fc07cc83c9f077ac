//! Reading `.npy` arrays (through `npyz`): float32 or float64, C order, with errors that name
//! the file.

use std::io::BufReader;
use std::path::Path;

use crate::error::KoopmanError;

/// A numeric array as stored: its shape and its values in C (row-major) order, widened to
/// `f64`.
#[derive(Clone, Debug, PartialEq)]
pub struct Array {
    pub shape: Vec<usize>,
    pub data: Vec<f64>,
}

fn open(path: &Path) -> Result<npyz::NpyFile<BufReader<std::fs::File>>, KoopmanError> {
    let file = std::fs::File::open(path).map_err(|e| KoopmanError::data(path, format!("cannot read: {e}")))?;
    let npy = npyz::NpyFile::new(BufReader::new(file))
        .map_err(|e| KoopmanError::data(path, format!("not a .npy file: {e}")))?;
    if npy.order() != npyz::Order::C {
        return Err(KoopmanError::data(path, "expected C (row-major) order, found Fortran order"));
    }
    Ok(npy)
}

/// The shape of the array in `path`, reading its header only.
pub fn shape(path: &Path) -> Result<Vec<usize>, KoopmanError> {
    Ok(open(path)?.shape().iter().map(|&d| d as usize).collect())
}

/// Reads a float32 or float64 array.
pub fn read(path: &Path) -> Result<Array, KoopmanError> {
    let npy = open(path)?;
    let shape: Vec<usize> = npy.shape().iter().map(|&d| d as usize).collect();
    let descr = npy.dtype().descr();
    let data = match npy.dtype() {
        npyz::DType::Plain(t) if t.type_char() == npyz::TypeChar::Float && t.size_field() == 4 => npy
            .into_vec::<f32>()
            .map_err(|e| KoopmanError::data(path, format!("cannot read float32 data: {e}")))?
            .into_iter()
            .map(f64::from)
            .collect(),
        npyz::DType::Plain(t) if t.type_char() == npyz::TypeChar::Float && t.size_field() == 8 => {
            npy.into_vec::<f64>().map_err(|e| KoopmanError::data(path, format!("cannot read float64 data: {e}")))?
        }
        _ => {
            return Err(KoopmanError::data(path, format!("expected float32 or float64 data, found dtype {descr}")));
        }
    };
    Ok(Array { shape, data })
}

/// Reads a float32 array of exactly `shape` (`None` matches any size along that axis).
pub fn read_f32(path: &Path, shape: &[Option<usize>]) -> Result<(Vec<usize>, Vec<f32>), KoopmanError> {
    let npy = open(path)?;
    let found: Vec<usize> = npy.shape().iter().map(|&d| d as usize).collect();
    let fits = found.len() == shape.len() && found.iter().zip(shape).all(|(&f, s)| s.is_none_or(|s| s == f));
    if !fits || found.contains(&0) {
        let want: Vec<String> = shape.iter().map(|s| s.map_or("_".to_owned(), |s| s.to_string())).collect();
        return Err(KoopmanError::data(path, format!("expected shape ({}), found {found:?}", want.join(", "))));
    }
    let descr = npy.dtype().descr();
    let data = npy
        .into_vec::<f32>()
        .map_err(|e| KoopmanError::data(path, format!("expected float32 data, found dtype {descr}: {e}")))?;
    Ok((found, data))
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
}
