//! A bit-exact serde format of 64-bit words, for the records replay needs: every primitive is
//! one word (an `f64` its bits, integers and `bool` zero-extended, a `char` its scalar value),
//! in declaration order, with no names; an `Option` is a word 0 or 1 then the value; an enum's
//! variant is its index as a word, then its fields; a sequence, string or byte string is its
//! length as a word, then its elements (a string's bytes one per word). Fixed-size values
//! (structs of numbers, arrays, tuples) therefore always take the same number of words.
//!
//! Serializing into a caller's slice ([`to_words`]) allocates nothing, so the loop thread and
//! the simulated drive can write their records with it; reading back ([`from_words`]) is for
//! the other side. The format is not self-describing: a value reads back only as the type it
//! was written as (a record's version says which).

use serde::de::{self, DeserializeSeed, IntoDeserializer, Visitor};
use serde::{Deserialize, Serialize, ser};

/// Why a value could not be written or read.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum WordsError {
    /// The slice is too short for the value.
    #[error("the value needs more than the {0} words given")]
    OutOfSpace(usize),
    /// The words end before the value does.
    #[error("the words end at word {0}, inside the value")]
    Truncated(usize),
    /// A word that cannot be what the type says (a bool of 2, a char out of range, …).
    #[error("word {at} is not a valid {what}")]
    Invalid {
        /// Where.
        at: usize,
        /// What was expected.
        what: &'static str,
    },
    /// The format cannot hold this (self-describing reads, maps of unknown length).
    #[error("not supported by the word format: {0}")]
    Unsupported(&'static str),
    /// A type's own error.
    #[error("{0}")]
    Custom(String),
}

impl ser::Error for WordsError {
    fn custom<T: std::fmt::Display>(msg: T) -> Self {
        WordsError::Custom(msg.to_string())
    }
}

impl de::Error for WordsError {
    fn custom<T: std::fmt::Display>(msg: T) -> Self {
        WordsError::Custom(msg.to_string())
    }
}

/// Write `value` into `out`; the number of words written. Allocates nothing.
pub fn to_words<T: Serialize + ?Sized>(value: &T, out: &mut [u64]) -> Result<usize, WordsError> {
    let mut s = Writer {
        out: Some(out),
        at: 0,
    };
    value.serialize(&mut s)?;
    Ok(s.at)
}

/// How many words `value` takes (allocates nothing).
pub fn word_count<T: Serialize + ?Sized>(value: &T) -> Result<usize, WordsError> {
    let mut s = Writer { out: None, at: 0 };
    value.serialize(&mut s)?;
    Ok(s.at)
}

/// `value` as a vector of words.
pub fn to_vec<T: Serialize + ?Sized>(value: &T) -> Result<Vec<u64>, WordsError> {
    let mut out = vec![0; word_count(value)?];
    to_words(value, &mut out)?;
    Ok(out)
}

/// Read a `T` from the start of `words`; the value and the words it took.
pub fn from_words<'de, T: Deserialize<'de>>(words: &[u64]) -> Result<(T, usize), WordsError> {
    let mut d = Reader { words, at: 0 };
    let value = T::deserialize(&mut d)?;
    Ok((value, d.at))
}

/// Little-endian bytes back to words; `None` when the length is not a multiple of 8.
pub fn from_le_bytes(bytes: &[u8]) -> Option<Vec<u64>> {
    (bytes.len().is_multiple_of(8)).then(|| {
        bytes
            .chunks_exact(8)
            .map(|c| u64::from_le_bytes(c.try_into().unwrap_or([0; 8])))
            .collect()
    })
}

/// Where words go: a slice, or nowhere (counting only).
struct Writer<'a> {
    out: Option<&'a mut [u64]>,
    at: usize,
}

impl Writer<'_> {
    fn put(&mut self, word: u64) -> Result<(), WordsError> {
        if let Some(out) = &mut self.out {
            *out.get_mut(self.at)
                .ok_or(WordsError::OutOfSpace(self.at))? = word;
        }
        self.at += 1;
        Ok(())
    }
}

macro_rules! put_as_word {
    ($($name:ident: $t:ty => $conv:expr),* $(,)?) => {
        $(fn $name(self, v: $t) -> Result<(), WordsError> {
            #[allow(clippy::redundant_closure_call)]
            self.put(($conv)(v))
        })*
    };
}

impl ser::Serializer for &mut Writer<'_> {
    type Ok = ();
    type Error = WordsError;
    type SerializeSeq = Self;
    type SerializeTuple = Self;
    type SerializeTupleStruct = Self;
    type SerializeTupleVariant = Self;
    type SerializeMap = Self;
    type SerializeStruct = Self;
    type SerializeStructVariant = Self;

    put_as_word! {
        serialize_bool: bool => u64::from,
        serialize_i8: i8 => |v: i8| v as i64 as u64,
        serialize_i16: i16 => |v: i16| v as i64 as u64,
        serialize_i32: i32 => |v: i32| v as i64 as u64,
        serialize_i64: i64 => |v: i64| v as u64,
        serialize_u8: u8 => u64::from,
        serialize_u16: u16 => u64::from,
        serialize_u32: u32 => u64::from,
        serialize_u64: u64 => |v| v,
        serialize_f32: f32 => |v: f32| u64::from(v.to_bits()),
        serialize_f64: f64 => f64::to_bits,
        serialize_char: char => |v: char| u64::from(v as u32),
    }

    fn serialize_str(self, v: &str) -> Result<(), WordsError> {
        self.serialize_bytes(v.as_bytes())
    }

    fn serialize_bytes(self, v: &[u8]) -> Result<(), WordsError> {
        self.put(v.len() as u64)?;
        v.iter().try_for_each(|b| self.put(u64::from(*b)))
    }

    fn serialize_none(self) -> Result<(), WordsError> {
        self.put(0)
    }

    fn serialize_some<T: Serialize + ?Sized>(self, value: &T) -> Result<(), WordsError> {
        self.put(1)?;
        value.serialize(self)
    }

    fn serialize_unit(self) -> Result<(), WordsError> {
        Ok(())
    }

    fn serialize_unit_struct(self, _name: &'static str) -> Result<(), WordsError> {
        Ok(())
    }

    fn serialize_unit_variant(
        self,
        _name: &'static str,
        index: u32,
        _variant: &'static str,
    ) -> Result<(), WordsError> {
        self.put(u64::from(index))
    }

    fn serialize_newtype_struct<T: Serialize + ?Sized>(
        self,
        _name: &'static str,
        value: &T,
    ) -> Result<(), WordsError> {
        value.serialize(self)
    }

    fn serialize_newtype_variant<T: Serialize + ?Sized>(
        self,
        _name: &'static str,
        index: u32,
        _variant: &'static str,
        value: &T,
    ) -> Result<(), WordsError> {
        self.put(u64::from(index))?;
        value.serialize(self)
    }

    fn serialize_seq(self, len: Option<usize>) -> Result<Self, WordsError> {
        let len = len.ok_or(WordsError::Unsupported("a sequence of unknown length"))?;
        self.put(len as u64)?;
        Ok(self)
    }

    fn serialize_tuple(self, _len: usize) -> Result<Self, WordsError> {
        Ok(self)
    }

    fn serialize_tuple_struct(self, _name: &'static str, _len: usize) -> Result<Self, WordsError> {
        Ok(self)
    }

    fn serialize_tuple_variant(
        self,
        _name: &'static str,
        index: u32,
        _variant: &'static str,
        _len: usize,
    ) -> Result<Self, WordsError> {
        self.put(u64::from(index))?;
        Ok(self)
    }

    fn serialize_map(self, len: Option<usize>) -> Result<Self, WordsError> {
        let len = len.ok_or(WordsError::Unsupported("a map of unknown length"))?;
        self.put(len as u64)?;
        Ok(self)
    }

    fn serialize_struct(self, _name: &'static str, _len: usize) -> Result<Self, WordsError> {
        Ok(self)
    }

    fn serialize_struct_variant(
        self,
        _name: &'static str,
        index: u32,
        _variant: &'static str,
        _len: usize,
    ) -> Result<Self, WordsError> {
        self.put(u64::from(index))?;
        Ok(self)
    }

    fn is_human_readable(&self) -> bool {
        false
    }
}

macro_rules! compound {
    ($($trait:ident :: $method:ident),* $(,)?) => {
        $(impl ser::$trait for &mut Writer<'_> {
            type Ok = ();
            type Error = WordsError;
            fn $method<T: Serialize + ?Sized>(&mut self, value: &T) -> Result<(), WordsError> {
                value.serialize(&mut **self)
            }
            fn end(self) -> Result<(), WordsError> {
                Ok(())
            }
        })*
    };
}

compound!(
    SerializeSeq::serialize_element,
    SerializeTuple::serialize_element,
    SerializeTupleStruct::serialize_field,
    SerializeTupleVariant::serialize_field,
);

macro_rules! keyed {
    ($($trait:ident),* $(,)?) => {
        $(impl ser::$trait for &mut Writer<'_> {
            type Ok = ();
            type Error = WordsError;
            fn serialize_field<T: Serialize + ?Sized>(
                &mut self,
                _key: &'static str,
                value: &T,
            ) -> Result<(), WordsError> {
                value.serialize(&mut **self)
            }
            fn end(self) -> Result<(), WordsError> {
                Ok(())
            }
        })*
    };
}

// Fields go in declaration order; their names are not written.
keyed!(SerializeStruct, SerializeStructVariant);

impl ser::SerializeMap for &mut Writer<'_> {
    type Ok = ();
    type Error = WordsError;
    fn serialize_key<T: Serialize + ?Sized>(&mut self, key: &T) -> Result<(), WordsError> {
        key.serialize(&mut **self)
    }
    fn serialize_value<T: Serialize + ?Sized>(&mut self, value: &T) -> Result<(), WordsError> {
        value.serialize(&mut **self)
    }
    fn end(self) -> Result<(), WordsError> {
        Ok(())
    }
}

struct Reader<'a> {
    words: &'a [u64],
    at: usize,
}

impl Reader<'_> {
    fn next(&mut self) -> Result<u64, WordsError> {
        let w = *self
            .words
            .get(self.at)
            .ok_or(WordsError::Truncated(self.at))?;
        self.at += 1;
        Ok(w)
    }

    fn length(&mut self) -> Result<usize, WordsError> {
        let at = self.at;
        let n = self.next()?;
        // A length beyond the words left cannot be right (each element takes a word at least,
        // a unit takes none, so allow what is left plus a little).
        if n > (self.words.len() - self.at) as u64 + 1024 {
            return Err(WordsError::Invalid { at, what: "length" });
        }
        Ok(n as usize)
    }

    fn bytes(&mut self) -> Result<Vec<u8>, WordsError> {
        let n = self.length()?;
        (0..n)
            .map(|_| {
                let at = self.at;
                u8::try_from(self.next()?).map_err(|_| WordsError::Invalid { at, what: "byte" })
            })
            .collect()
    }
}

macro_rules! read_as {
    ($($method:ident => $visit:ident: $conv:expr, $what:literal),* $(,)?) => {
        $(fn $method<V: Visitor<'de>>(self, visitor: V) -> Result<V::Value, WordsError> {
            let at = self.at;
            let w = self.next()?;
            #[allow(clippy::redundant_closure_call)]
            let v = ($conv)(w).ok_or(WordsError::Invalid { at, what: $what })?;
            visitor.$visit(v)
        })*
    };
}

impl<'de> de::Deserializer<'de> for &mut Reader<'_> {
    type Error = WordsError;

    fn deserialize_any<V: Visitor<'de>>(self, _visitor: V) -> Result<V::Value, WordsError> {
        Err(WordsError::Unsupported("a self-describing read"))
    }

    read_as! {
        deserialize_bool => visit_bool: |w| match w { 0 => Some(false), 1 => Some(true), _ => None }, "bool",
        deserialize_i8 => visit_i8: |w: u64| i8::try_from(w as i64).ok(), "i8",
        deserialize_i16 => visit_i16: |w: u64| i16::try_from(w as i64).ok(), "i16",
        deserialize_i32 => visit_i32: |w: u64| i32::try_from(w as i64).ok(), "i32",
        deserialize_i64 => visit_i64: |w: u64| Some(w as i64), "i64",
        deserialize_u8 => visit_u8: |w: u64| u8::try_from(w).ok(), "u8",
        deserialize_u16 => visit_u16: |w: u64| u16::try_from(w).ok(), "u16",
        deserialize_u32 => visit_u32: |w: u64| u32::try_from(w).ok(), "u32",
        deserialize_u64 => visit_u64: Some, "u64",
        deserialize_f32 => visit_f32: |w: u64| u32::try_from(w).ok().map(f32::from_bits), "f32",
        deserialize_f64 => visit_f64: |w| Some(f64::from_bits(w)), "f64",
        deserialize_char => visit_char: |w: u64| u32::try_from(w).ok().and_then(char::from_u32), "char",
    }

    fn deserialize_str<V: Visitor<'de>>(self, visitor: V) -> Result<V::Value, WordsError> {
        self.deserialize_string(visitor)
    }

    fn deserialize_string<V: Visitor<'de>>(self, visitor: V) -> Result<V::Value, WordsError> {
        let at = self.at;
        let s = String::from_utf8(self.bytes()?)
            .map_err(|_| WordsError::Invalid { at, what: "string" })?;
        visitor.visit_string(s)
    }

    fn deserialize_bytes<V: Visitor<'de>>(self, visitor: V) -> Result<V::Value, WordsError> {
        self.deserialize_byte_buf(visitor)
    }

    fn deserialize_byte_buf<V: Visitor<'de>>(self, visitor: V) -> Result<V::Value, WordsError> {
        visitor.visit_byte_buf(self.bytes()?)
    }

    fn deserialize_option<V: Visitor<'de>>(self, visitor: V) -> Result<V::Value, WordsError> {
        let at = self.at;
        match self.next()? {
            0 => visitor.visit_none(),
            1 => visitor.visit_some(self),
            _ => Err(WordsError::Invalid { at, what: "option" }),
        }
    }

    fn deserialize_unit<V: Visitor<'de>>(self, visitor: V) -> Result<V::Value, WordsError> {
        visitor.visit_unit()
    }

    fn deserialize_unit_struct<V: Visitor<'de>>(
        self,
        _name: &'static str,
        visitor: V,
    ) -> Result<V::Value, WordsError> {
        visitor.visit_unit()
    }

    fn deserialize_newtype_struct<V: Visitor<'de>>(
        self,
        _name: &'static str,
        visitor: V,
    ) -> Result<V::Value, WordsError> {
        visitor.visit_newtype_struct(self)
    }

    fn deserialize_seq<V: Visitor<'de>>(self, visitor: V) -> Result<V::Value, WordsError> {
        let n = self.length()?;
        visitor.visit_seq(Elements { r: self, left: n })
    }

    fn deserialize_tuple<V: Visitor<'de>>(
        self,
        len: usize,
        visitor: V,
    ) -> Result<V::Value, WordsError> {
        visitor.visit_seq(Elements { r: self, left: len })
    }

    fn deserialize_tuple_struct<V: Visitor<'de>>(
        self,
        _name: &'static str,
        len: usize,
        visitor: V,
    ) -> Result<V::Value, WordsError> {
        visitor.visit_seq(Elements { r: self, left: len })
    }

    fn deserialize_map<V: Visitor<'de>>(self, visitor: V) -> Result<V::Value, WordsError> {
        let n = self.length()?;
        visitor.visit_map(Elements { r: self, left: n })
    }

    fn deserialize_struct<V: Visitor<'de>>(
        self,
        _name: &'static str,
        fields: &'static [&'static str],
        visitor: V,
    ) -> Result<V::Value, WordsError> {
        visitor.visit_seq(Elements {
            r: self,
            left: fields.len(),
        })
    }

    fn deserialize_enum<V: Visitor<'de>>(
        self,
        _name: &'static str,
        _variants: &'static [&'static str],
        visitor: V,
    ) -> Result<V::Value, WordsError> {
        visitor.visit_enum(self)
    }

    fn deserialize_identifier<V: Visitor<'de>>(self, _visitor: V) -> Result<V::Value, WordsError> {
        Err(WordsError::Unsupported("identifiers"))
    }

    fn deserialize_ignored_any<V: Visitor<'de>>(self, _visitor: V) -> Result<V::Value, WordsError> {
        Err(WordsError::Unsupported("ignored values"))
    }

    fn is_human_readable(&self) -> bool {
        false
    }
}

struct Elements<'r, 'a> {
    r: &'r mut Reader<'a>,
    left: usize,
}

impl Elements<'_, '_> {
    /// The next of the elements (a sequence's, or a map's key), `None` after the last.
    fn next_of<'de, T: DeserializeSeed<'de>>(
        &mut self,
        seed: T,
    ) -> Result<Option<T::Value>, WordsError> {
        if self.left == 0 {
            return Ok(None);
        }
        self.left -= 1;
        seed.deserialize(&mut *self.r).map(Some)
    }
}

impl<'de> de::SeqAccess<'de> for Elements<'_, '_> {
    type Error = WordsError;
    fn next_element_seed<T: DeserializeSeed<'de>>(
        &mut self,
        seed: T,
    ) -> Result<Option<T::Value>, WordsError> {
        self.next_of(seed)
    }
    fn size_hint(&self) -> Option<usize> {
        Some(self.left)
    }
}

impl<'de> de::MapAccess<'de> for Elements<'_, '_> {
    type Error = WordsError;
    fn next_key_seed<K: DeserializeSeed<'de>>(
        &mut self,
        seed: K,
    ) -> Result<Option<K::Value>, WordsError> {
        self.next_of(seed)
    }
    fn next_value_seed<V: DeserializeSeed<'de>>(
        &mut self,
        seed: V,
    ) -> Result<V::Value, WordsError> {
        seed.deserialize(&mut *self.r)
    }
}

impl<'de> de::EnumAccess<'de> for &mut Reader<'_> {
    type Error = WordsError;
    type Variant = Self;
    fn variant_seed<V: DeserializeSeed<'de>>(
        self,
        seed: V,
    ) -> Result<(V::Value, Self), WordsError> {
        let at = self.at;
        let index = u32::try_from(self.next()?).map_err(|_| WordsError::Invalid {
            at,
            what: "variant",
        })?;
        let value = seed.deserialize(index.into_deserializer())?;
        Ok((value, self))
    }
}

impl<'de> de::VariantAccess<'de> for &mut Reader<'_> {
    type Error = WordsError;
    fn unit_variant(self) -> Result<(), WordsError> {
        Ok(())
    }
    fn newtype_variant_seed<T: DeserializeSeed<'de>>(
        self,
        seed: T,
    ) -> Result<T::Value, WordsError> {
        seed.deserialize(self)
    }
    fn tuple_variant<V: Visitor<'de>>(
        self,
        len: usize,
        visitor: V,
    ) -> Result<V::Value, WordsError> {
        visitor.visit_seq(Elements { r: self, left: len })
    }
    fn struct_variant<V: Visitor<'de>>(
        self,
        fields: &'static [&'static str],
        visitor: V,
    ) -> Result<V::Value, WordsError> {
        visitor.visit_seq(Elements {
            r: self,
            left: fields.len(),
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{Vector2, Vector3};

    #[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
    enum Shape {
        Dot,
        Line(f64, f64),
        Named { name: String, at: Vector2<f64> },
    }

    #[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
    struct Many {
        a: u8,
        b: i32,
        flag: bool,
        v: Vector3<f64>,
        maybe: Option<[u16; 3]>,
        shapes: Vec<Shape>,
        boxed: Box<Shape>,
        tuple: (u64, f32),
    }

    #[test]
    fn every_kind_of_value_reads_back_bit_for_bit() {
        let value = Many {
            a: 7,
            b: -3,
            flag: true,
            v: Vector3::new(0.1, -0.0, f64::NAN),
            maybe: Some([1, 2, 65535]),
            shapes: vec![
                Shape::Dot,
                Shape::Line(1.5, f64::INFINITY),
                Shape::Named {
                    name: "één".into(),
                    at: Vector2::new(1e-300, 2.0),
                },
            ],
            boxed: Box::new(Shape::Line(-1.0, 0.0)),
            tuple: (u64::MAX, 0.25),
        };
        let words = to_vec(&value).unwrap();
        assert_eq!(words.len(), word_count(&value).unwrap());
        let (back, used): (Many, usize) = from_words(&words).unwrap();
        assert_eq!(used, words.len());
        assert_eq!(to_vec(&back).unwrap(), words, "the same words again");
        assert!(back.v.z.is_nan() && back.v.y.is_sign_negative());
        assert_eq!(back.shapes, value.shapes);
    }

    #[test]
    fn a_short_slice_is_out_of_space_and_short_words_are_truncated() {
        let v = (1u64, 2u64, 3u64);
        let mut out = [0u64; 2];
        assert_eq!(to_words(&v, &mut out), Err(WordsError::OutOfSpace(2)));
        assert_eq!(
            from_words::<(u64, u64, u64)>(&[1, 2]).unwrap_err(),
            WordsError::Truncated(2)
        );
        assert!(matches!(
            from_words::<bool>(&[2]).unwrap_err(),
            WordsError::Invalid { at: 0, .. }
        ));
    }

    #[test]
    fn bytes_round_trip_little_endian() {
        let words = [1u64, u64::MAX, 0x0102_0304_0506_0708];
        let bytes: Vec<u8> = words.iter().flat_map(|w| w.to_le_bytes()).collect();
        assert_eq!(bytes[0], 1);
        assert_eq!(from_le_bytes(&bytes).unwrap(), words);
        assert!(from_le_bytes(&bytes[..7]).is_none());
    }
}
