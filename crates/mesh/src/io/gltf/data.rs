//! The bytes a glTF file points to: percent-decoded URIs checked by the untrusted-input
//! rules, data URIs, buffers read up to their `byteLength`, buffer views and accessors
//! (sparse, normalized, strided).

use super::*;

/// Minimal percent-decoding for relative URIs (`my%20file.bin`).
pub(super) fn percent_decode(uri: &str) -> String {
    let b = uri.as_bytes();
    let mut out = Vec::with_capacity(b.len());
    let mut i = 0;
    while i < b.len() {
        if b[i] == b'%'
            && i + 2 < b.len()
            && let Some(v) = std::str::from_utf8(&b[i + 1..i + 3])
                .ok()
                .and_then(|h| u8::from_str_radix(h, 16).ok())
        {
            out.push(v);
            i += 3;
        } else {
            out.push(b[i]);
            i += 1;
        }
    }
    String::from_utf8_lossy(&out).into_owned()
}

/// Where a non-`data:` URI may be read from: the folder of the file that names it, and
/// whether references may leave it.
#[derive(Clone, Copy)]
pub(super) struct Refs<'p> {
    pub(super) base_dir: Option<&'p Path>,
    pub(super) opts: &'p LoadOptions,
}

/// The file an external URI names, checked by [`resolve_reference`] (percent-decoded
/// first, as the glTF spec asks); the error says why it is refused. Nothing is read.
pub(super) fn external_file(uri: &str, refs: Refs, what: &str) -> Result<PathBuf> {
    let Some(dir) = refs.base_dir else {
        return Err(invalid(format!(
            "{what} refers to external file '{uri}', but no base directory was given"
        )));
    };
    resolve_reference(dir, &percent_decode(uri), refs.opts).map_err(|why| {
        MeshError::new(MeshErrorKind::Io(format!(
            "{what}: reference '{uri}' refused: {why}"
        )))
    })
}

/// Decode a base64 `data:` URI (`rest` is what follows `data:`).
pub(super) fn data_uri(rest: &str, what: &str) -> Result<Vec<u8>> {
    let Some((_, payload)) = rest.split_once(";base64,") else {
        return Err(invalid(format!(
            "{what}: only base64 data URIs are supported"
        )));
    };
    crate::io::base64::decode(payload).map_err(|e| invalid(format!("{what}: {e}")))
}

/// The bytes an image URI points to: a base64 `data:` URI or a texture file beside the
/// asset (at most [`MAX_TEXTURE_FILE_BYTES`]).
pub(super) fn image_bytes(uri: &str, refs: Refs, what: &str) -> Result<Vec<u8>> {
    if let Some(rest) = uri.strip_prefix("data:") {
        return data_uri(rest, what);
    }
    let file = external_file(uri, refs, what)?;
    read_regular_file(&file, MAX_TEXTURE_FILE_BYTES).map_err(|e| {
        MeshError::new(MeshErrorKind::Io(format!(
            "{what}: cannot read '{}': {e}",
            file.display()
        )))
    })
}

/// The data of every buffer (GLB BIN chunk, data URI or external file), each checked
/// to be at least `byteLength` long; an external file is read up to `byteLength` only.
pub(super) fn load_buffers<'a>(
    root: &json::Root,
    bin: Option<&'a [u8]>,
    refs: Refs,
) -> Result<Vec<Cow<'a, [u8]>>> {
    let mut out = Vec::with_capacity(root.buffers.len());
    for (i, buffer) in root.buffers.iter().enumerate() {
        let what = format!("buffer {i}");
        let need = buffer.byte_length.0;
        let data: Cow<[u8]> =
            match &buffer.uri {
                None => Cow::Borrowed(bin.ok_or_else(|| {
                    invalid(format!("{what} has no uri and there is no GLB BIN chunk"))
                })?),
                Some(uri) => match uri.strip_prefix("data:") {
                    Some(rest) => Cow::Owned(data_uri(rest, &what)?),
                    None => {
                        let file = external_file(uri, refs, &what)?;
                        let at = |e: String| format!("{what}: '{}': {e}", file.display());
                        Cow::Owned(read_regular_prefix(&file, need, MAX_BUFFER_BYTES).map_err(
                            |e| match e {
                                PrefixError::Short(e) => truncated(at(e)),
                                PrefixError::Refused(e) => MeshError::new(MeshErrorKind::Io(
                                    format!("cannot read {}", at(e)),
                                )),
                            },
                        )?)
                    }
                },
            };
        if (data.len() as u64) < need {
            return Err(truncated(format!(
                "{what} has {} bytes, but its byteLength is {need}",
                data.len()
            )));
        }
        out.push(data);
    }
    Ok(out)
}

/// The bytes of a buffer view and its stride.
pub(super) fn view_bytes<'b>(
    root: &json::Root,
    buffers: &'b [Cow<[u8]>],
    view: usize,
) -> Result<(&'b [u8], Option<usize>)> {
    let v = entry(&root.buffer_views, "buffer view", view)?;
    let data = buffers.get(v.buffer.value()).ok_or_else(|| {
        invalid(format!(
            "buffer view {view} uses missing buffer {}",
            v.buffer.value()
        ))
    })?;
    let start = v.byte_offset.map_or(0, |o| o.0);
    let end = start.checked_add(v.byte_length.0);
    let slice = end
        .and_then(|end| data.get(usize::try_from(start).ok()?..usize::try_from(end).ok()?))
        .ok_or_else(|| {
            truncated(format!(
                "buffer view {view} reaches past the end of its buffer"
            ))
        })?;
    Ok((slice, v.byte_stride.map(|s| s.0)))
}

pub(super) fn component(
    bytes: &[u8],
    at: usize,
    ct: ComponentType,
    normalized: bool,
) -> Option<f64> {
    let b = bytes.get(at..at.checked_add(ct.size())?)?;
    Some(match ct {
        ComponentType::I8 => {
            let x = f64::from(b[0] as i8);
            if normalized { (x / 127.0).max(-1.0) } else { x }
        }
        ComponentType::U8 => {
            let x = f64::from(b[0]);
            if normalized { x / 255.0 } else { x }
        }
        ComponentType::I16 => {
            let x = f64::from(i16::from_le_bytes([b[0], b[1]]));
            if normalized {
                (x / 32767.0).max(-1.0)
            } else {
                x
            }
        }
        ComponentType::U16 => {
            let x = f64::from(u16::from_le_bytes([b[0], b[1]]));
            if normalized { x / 65535.0 } else { x }
        }
        ComponentType::U32 => f64::from(u32::from_le_bytes([b[0], b[1], b[2], b[3]])),
        ComponentType::F32 => f64::from(f32::from_le_bytes([b[0], b[1], b[2], b[3]])),
    })
}

/// Largest element count we decode from an accessor without a buffer view (zeros +
/// sparse), to keep corrupt counts from allocating unbounded memory; it is also capped
/// by the size of the file's buffers.
const MAX_VIRTUAL_COUNT: usize = 1 << 26;

/// Decoded accessor: `count` elements of `comps` components each, row-major.
pub(super) struct Decoded {
    pub(super) comps: usize,
    pub(super) data: Vec<f64>,
}

impl Decoded {
    pub(super) fn count(&self) -> usize {
        self.data.len() / self.comps.max(1)
    }
    pub(super) fn row(&self, i: usize) -> &[f64] {
        &self.data[i * self.comps..(i + 1) * self.comps]
    }
}

/// Decode accessor `index` into f64 values (normalized integers mapped to 0..1 / -1..1).
pub(super) fn read_accessor(
    root: &json::Root,
    buffers: &[Cow<[u8]>],
    index: usize,
) -> Result<Decoded> {
    let acc = entry(&root.accessors, "accessor", index)?;
    let what = || format!("accessor {index}");
    let Checked::Valid(GenericComponentType(ct)) = acc.component_type else {
        return Err(invalid(format!("{} has an invalid componentType", what())));
    };
    let Checked::Valid(ty) = acc.type_ else {
        return Err(invalid(format!("{} has an invalid type", what())));
    };
    let comps = ty.multiplicity();
    if matches!(ty, Type::Mat2 | Type::Mat3) && ct.size() < 4 {
        return Err(invalid(format!(
            "{}: padded 8/16-bit matrices are not supported",
            what()
        )));
    }
    let csize = ct.size();
    let elem = comps * csize;
    let count =
        usize::try_from(acc.count.0).map_err(|_| invalid(format!("{}: bad count", what())))?;
    let mut data;
    match acc.buffer_view {
        Some(view) => {
            let (bytes, stride) = view_bytes(root, buffers, view.value())?;
            let stride = stride.unwrap_or(elem);
            if stride < elem {
                return Err(invalid(format!(
                    "{}: byteStride {stride} < element size {elem}",
                    what()
                )));
            }
            let offset = usize::try_from(acc.byte_offset.map_or(0, |o| o.0)).unwrap_or(usize::MAX);
            if count > 0 {
                let end = (count - 1)
                    .checked_mul(stride)
                    .and_then(|x| x.checked_add(offset))
                    .and_then(|x| x.checked_add(elem));
                if end.is_none_or(|e| e > bytes.len()) {
                    return Err(truncated(format!(
                        "{}: {count} elements do not fit in buffer view {} ({} bytes)",
                        what(),
                        view.value(),
                        bytes.len()
                    )));
                }
            }
            data = Vec::with_capacity(count * comps);
            for i in 0..count {
                let base = offset + i * stride;
                for c in 0..comps {
                    let x = component(bytes, base + c * csize, ct, acc.normalized)
                        .ok_or_else(|| truncated(format!("{} is cut off", what())))?;
                    data.push(x);
                }
            }
        }
        None => {
            // All zeros (plus sparse values): a count beyond what the file's buffers
            // could describe is corrupt, and would allocate `count * comps * 8` bytes.
            let buffer_bytes: usize = buffers.iter().map(|b| b.len()).sum();
            if count > MAX_VIRTUAL_COUNT || count > buffer_bytes.saturating_add(1 << 16) {
                return Err(invalid(format!(
                    "{}: count {count} without a buffer view (the buffers hold {buffer_bytes} bytes)",
                    what()
                )));
            }
            data = vec![0.0; count * comps];
        }
    }
    if let Some(sparse) = &acc.sparse {
        let n = usize::try_from(sparse.count.0).unwrap_or(usize::MAX);
        let Checked::Valid(json::accessor::IndexComponentType(ict)) = sparse.indices.component_type
        else {
            return Err(invalid(format!("{}: invalid sparse index type", what())));
        };
        let (ibytes, _) = view_bytes(root, buffers, sparse.indices.buffer_view.value())?;
        let (vbytes, _) = view_bytes(root, buffers, sparse.values.buffer_view.value())?;
        let ioff = usize::try_from(sparse.indices.byte_offset.0).unwrap_or(usize::MAX);
        let voff = usize::try_from(sparse.values.byte_offset.0).unwrap_or(usize::MAX);
        if n > count {
            return Err(invalid(format!(
                "{}: sparse count {n} > count {count}",
                what()
            )));
        }
        for s in 0..n {
            let target = component(ibytes, ioff.saturating_add(s * ict.size()), ict, false)
                .ok_or_else(|| truncated(format!("{}: sparse indices are cut off", what())))?
                as usize;
            if target >= count {
                return Err(invalid(format!(
                    "{}: sparse index {target} >= count {count}",
                    what()
                )));
            }
            for c in 0..comps {
                let at = voff.saturating_add(s * elem + c * csize);
                data[target * comps + c] = component(vbytes, at, ct, acc.normalized)
                    .ok_or_else(|| truncated(format!("{}: sparse values are cut off", what())))?;
            }
        }
    }
    Ok(Decoded { comps, data })
}

/// Read an accessor that must have `comps` components (or one of `alt`).
pub(super) fn read_attr(
    root: &json::Root,
    buffers: &[Cow<[u8]>],
    index: usize,
    name: &str,
    comps: &[usize],
) -> Result<Decoded> {
    let d = read_accessor(root, buffers, index)?;
    if !comps.contains(&d.comps) {
        return Err(invalid(format!(
            "{name} accessor {index} has {} components (expected {comps:?})",
            d.comps
        )));
    }
    Ok(d)
}
