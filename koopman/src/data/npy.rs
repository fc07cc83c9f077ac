//! Reading `.npy` arrays (through `npyz`): float32 or float64, C or Fortran order (returned in
//! C order), with errors that name the file.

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
    npyz::NpyFile::new(BufReader::new(file)).map_err(|e| KoopmanError::data(path, format!("not a .npy file: {e}")))
}

/// `data` of `shape` stored in Fortran (column-major) order, in C order.
fn fortran_to_c(shape: &[usize], data: Vec<f64>) -> Vec<f64> {
    if shape.len() < 2 {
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

/// The shape of the array in `path`, reading its header only.
pub fn shape(path: &Path) -> Result<Vec<usize>, KoopmanError> {
    Ok(open(path)?.shape().iter().map(|&d| d as usize).collect())
}

/// Reads a float32 or float64 array.
pub fn read(path: &Path) -> Result<Array, KoopmanError> {
    let npy = open(path)?;
    let shape: Vec<usize> = npy.shape().iter().map(|&d| d as usize).collect();
    let fortran = npy.order() == npyz::Order::Fortran;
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
    let data = if fortran { fortran_to_c(&shape, data) } else { data };
    Ok(Array { shape, data })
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
