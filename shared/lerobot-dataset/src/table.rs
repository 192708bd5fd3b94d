//! Parquet through arrow: the few column shapes LeRobot uses (scalars, fixed-length vectors,
//! lists of strings or numbers), read leniently (a vector written as a variable list, float64,
//! int32: lerobot's writers have produced all of these) and written as lerobot writes them.

use crate::{LeRobotError, Result, io_err};
use arrow_array::builder::{Float64Builder, Int64Builder, ListBuilder, StringBuilder};
use arrow_array::cast::AsArray;
use arrow_array::types::{Float32Type, Float64Type, Int32Type, Int64Type};
use arrow_array::{Array, ArrayRef, FixedSizeListArray, Float32Array, Float64Array, Int64Array, RecordBatch, StringArray};
use arrow_schema::{DataType, Field, Schema};
use parquet::arrow::ArrowWriter;
use parquet::arrow::arrow_reader::ParquetRecordBatchReaderBuilder;
use parquet::basic::Compression;
use parquet::file::properties::WriterProperties;
use std::collections::HashMap;
use std::path::Path;
use std::sync::Arc;

fn pq_err(path: &Path) -> impl FnOnce(parquet::errors::ParquetError) -> LeRobotError + '_ {
    move |e| LeRobotError::Parquet {
        path: path.to_path_buf(),
        message: e.to_string(),
    }
}

fn arrow_err(path: &Path) -> impl FnOnce(arrow_schema::ArrowError) -> LeRobotError + '_ {
    move |e| LeRobotError::Parquet {
        path: path.to_path_buf(),
        message: e.to_string(),
    }
}

/// Columns of one table being built, in order.
#[derive(Default)]
pub struct TableBuilder {
    fields: Vec<Field>,
    columns: Vec<ArrayRef>,
    metadata: HashMap<String, String>,
}

impl TableBuilder {
    pub fn int64(&mut self, name: &str, values: Vec<i64>) {
        self.push(name, Arc::new(Int64Array::from(values)));
    }
    pub fn float32(&mut self, name: &str, values: Vec<f32>) {
        self.push(name, Arc::new(Float32Array::from(values)));
    }
    pub fn float64(&mut self, name: &str, values: Vec<f64>) {
        self.push(name, Arc::new(Float64Array::from(values)));
    }
    pub fn string(&mut self, name: &str, values: Vec<String>) {
        self.push(name, Arc::new(StringArray::from(values)));
    }
    /// A fixed-length float32 vector per row (`values` row-major): what `datasets.Sequence(length=n)`
    /// is in arrow.
    pub fn vector_f32(&mut self, name: &str, width: usize, values: Vec<f32>) {
        let item = Arc::new(Field::new("item", DataType::Float32, true));
        let array = FixedSizeListArray::new(
            item,
            width as i32,
            Arc::new(Float32Array::from(values)),
            None,
        );
        self.push(name, Arc::new(array));
    }
    pub fn string_lists(&mut self, name: &str, rows: &[Vec<String>]) {
        let mut b = ListBuilder::new(StringBuilder::new());
        for row in rows {
            for s in row {
                b.values().append_value(s);
            }
            b.append(true);
        }
        self.push(name, Arc::new(b.finish()));
    }
    pub fn f64_lists(&mut self, name: &str, rows: &[Vec<f64>]) {
        let mut b = ListBuilder::new(Float64Builder::new());
        for row in rows {
            b.values().append_slice(row);
            b.append(true);
        }
        self.push(name, Arc::new(b.finish()));
    }
    pub fn i64_lists(&mut self, name: &str, rows: &[Vec<i64>]) {
        let mut b = ListBuilder::new(Int64Builder::new());
        for row in rows {
            b.values().append_slice(row);
            b.append(true);
        }
        self.push(name, Arc::new(b.finish()));
    }
    pub fn metadata(&mut self, key: &str, value: String) {
        self.metadata.insert(key.to_string(), value);
    }
    fn push(&mut self, name: &str, array: ArrayRef) {
        self.fields
            .push(Field::new(name, array.data_type().clone(), true));
        self.columns.push(array);
    }

    /// Writes the table as one parquet file (snappy, as lerobot), written beside and renamed.
    pub fn write(self, path: &Path) -> Result<()> {
        if let Some(dir) = path.parent() {
            std::fs::create_dir_all(dir).map_err(io_err(dir))?;
        }
        let schema = Arc::new(Schema::new_with_metadata(self.fields, self.metadata));
        let batch = RecordBatch::try_new(schema.clone(), self.columns).map_err(arrow_err(path))?;
        let part = path.with_extension("parquet.part");
        let file = std::fs::File::create(&part).map_err(io_err(&part))?;
        let props = WriterProperties::builder()
            .set_compression(Compression::SNAPPY)
            .build();
        let mut w = ArrowWriter::try_new(file, schema, Some(props)).map_err(pq_err(path))?;
        w.write(&batch).map_err(pq_err(path))?;
        w.close().map_err(pq_err(path))?;
        std::fs::rename(&part, path).map_err(io_err(path))?;
        Ok(())
    }
}

/// A whole parquet file: its batches and its key-value metadata.
pub struct Table {
    pub batches: Vec<RecordBatch>,
    pub metadata: HashMap<String, String>,
    pub rows: usize,
}

pub fn read(path: &Path) -> Result<Table> {
    let file = std::fs::File::open(path).map_err(io_err(path))?;
    let builder = ParquetRecordBatchReaderBuilder::try_new(file).map_err(pq_err(path))?;
    let metadata = builder.schema().metadata().clone();
    let reader = builder.build().map_err(pq_err(path))?;
    let mut batches = Vec::new();
    let mut rows = 0;
    for b in reader {
        let b = b.map_err(arrow_err(path))?;
        rows += b.num_rows();
        batches.push(b);
    }
    Ok(Table {
        batches,
        metadata,
        rows,
    })
}

fn feature_err(path: &Path, name: &str, message: impl Into<String>) -> LeRobotError {
    LeRobotError::Feature {
        path: path.to_path_buf(),
        feature: name.to_string(),
        message: message.into(),
    }
}

impl Table {
    pub fn has(&self, name: &str) -> bool {
        self.batches
            .first()
            .is_some_and(|b| b.schema().column_with_name(name).is_some())
    }

    fn columns<'a>(&'a self, path: &Path, name: &str) -> Result<Vec<&'a ArrayRef>> {
        self.batches
            .iter()
            .map(|b| {
                b.column_by_name(name)
                    .ok_or_else(|| feature_err(path, name, "no such column"))
            })
            .collect()
    }

    /// An integer column (int64 or int32).
    pub fn i64s(&self, path: &Path, name: &str) -> Result<Vec<i64>> {
        let mut out = Vec::with_capacity(self.rows);
        for a in self.columns(path, name)? {
            match a.data_type() {
                DataType::Int64 => out.extend(a.as_primitive::<Int64Type>().iter().map(|v| v.unwrap_or(-1))),
                DataType::Int32 => out.extend(a.as_primitive::<Int32Type>().iter().map(|v| v.map_or(-1, i64::from))),
                t => return Err(feature_err(path, name, format!("{t}, expected an integer"))),
            }
        }
        Ok(out)
    }

    /// A float column (float32 or float64).
    pub fn f64s(&self, path: &Path, name: &str) -> Result<Vec<f64>> {
        let mut out = Vec::with_capacity(self.rows);
        for a in self.columns(path, name)? {
            match a.data_type() {
                DataType::Float64 => out.extend(a.as_primitive::<Float64Type>().iter().map(|v| v.unwrap_or(f64::NAN))),
                DataType::Float32 => out.extend(a.as_primitive::<Float32Type>().iter().map(|v| v.map_or(f64::NAN, f64::from))),
                t => return Err(feature_err(path, name, format!("{t}, expected a float"))),
            }
        }
        Ok(out)
    }

    pub fn strings(&self, path: &Path, name: &str) -> Result<Vec<String>> {
        let mut out = Vec::with_capacity(self.rows);
        for a in self.columns(path, name)? {
            match a.data_type() {
                DataType::Utf8 => out.extend(a.as_string::<i32>().iter().map(|v| v.unwrap_or("").to_string())),
                DataType::LargeUtf8 => out.extend(a.as_string::<i64>().iter().map(|v| v.unwrap_or("").to_string())),
                t => return Err(feature_err(path, name, format!("{t}, expected strings"))),
            }
        }
        Ok(out)
    }

    pub fn string_lists(&self, path: &Path, name: &str) -> Result<Vec<Vec<String>>> {
        let mut out = Vec::with_capacity(self.rows);
        for a in self.columns(path, name)? {
            let DataType::List(_) = a.data_type() else {
                return Err(feature_err(path, name, format!("{}, expected a list of strings", a.data_type())));
            };
            let list = a.as_list::<i32>();
            for i in 0..list.len() {
                let v = list.value(i);
                let s = v
                    .as_string_opt::<i32>()
                    .ok_or_else(|| feature_err(path, name, "list items are not strings"))?;
                out.push(s.iter().map(|x| x.unwrap_or("").to_string()).collect());
            }
        }
        Ok(out)
    }

    /// A vector column as float32, row-major, with its width: a fixed-size or variable list of
    /// float32 / float64 (every row the same length), or a scalar float column (width 1).
    pub fn vectors_f32(&self, path: &Path, name: &str) -> Result<(usize, Vec<f32>)> {
        let mut out = Vec::new();
        let mut width: Option<usize> = None;
        let check = |w: usize, width: &mut Option<usize>| -> Result<()> {
            match *width {
                None => {
                    *width = Some(w);
                    Ok(())
                }
                Some(x) if x == w => Ok(()),
                Some(x) => Err(feature_err(path, name, format!("rows of {x} and of {w} numbers"))),
            }
        };
        for a in self.columns(path, name)? {
            match a.data_type() {
                DataType::Float32 | DataType::Float64 => {
                    check(1, &mut width)?;
                    push_floats(&mut out, a.as_ref(), path, name)?;
                }
                DataType::FixedSizeList(_, n) => {
                    check(*n as usize, &mut width)?;
                    let l = a.as_fixed_size_list();
                    push_floats(&mut out, l.values().slice(l.offset() * *n as usize, l.len() * *n as usize).as_ref(), path, name)?;
                }
                DataType::List(_) => {
                    let l = a.as_list::<i32>();
                    for i in 0..l.len() {
                        let v = l.value(i);
                        check(v.len(), &mut width)?;
                        push_floats(&mut out, v.as_ref(), path, name)?;
                    }
                }
                t => return Err(feature_err(path, name, format!("{t}, expected float vectors"))),
            }
        }
        Ok((width.unwrap_or(0), out))
    }
}

fn push_floats(out: &mut Vec<f32>, a: &dyn Array, path: &Path, name: &str) -> Result<()> {
    match a.data_type() {
        DataType::Float32 => out.extend(a.as_primitive::<Float32Type>().iter().map(|v| v.unwrap_or(f32::NAN))),
        // lerobot casts float64 to float32 on load: so do we.
        DataType::Float64 => out.extend(a.as_primitive::<Float64Type>().iter().map(|v| v.map_or(f32::NAN, |x| x as f32))),
        t => return Err(feature_err(path, name, format!("items of {t}, expected floats"))),
    }
    Ok(())
}
