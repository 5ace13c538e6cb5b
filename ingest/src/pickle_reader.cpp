// The safe pickle reader (pickle_reader.hpp). Opcode values and meanings follow CPython's
// Lib/pickletools.py documentation; NumPy's reduce tuples follow numpy/core/_methods and the
// ndarray/dtype __reduce__ implementations.
#include "pickle_reader.hpp"

#include <bit>
#include <cstring>
#include <limits>
#include <map>
#include <optional>

#include "pmp/formats/npy.hpp"

namespace pmp::ingest::pickle {

const Object* Object::get(std::string_view key) const {
  if (kind != Kind::kDict) return nullptr;
  // The last entry wins, as a repeated key replaces the earlier value in Python.
  for (auto it = entries.rbegin(); it != entries.rend(); ++it)
    if (it->first->kind == Kind::kStr && it->first->text == key) return it->second;
  return nullptr;
}

std::string Object::describe() const {
  switch (kind) {
    case Kind::kNone:
      return "None";
    case Kind::kBool:
      return "bool";
    case Kind::kInt:
      return "int";
    case Kind::kFloat:
      return "float";
    case Kind::kStr:
      return "str";
    case Kind::kBytes:
      return "bytes";
    case Kind::kList:
      return "list";
    case Kind::kTuple:
      return "tuple";
    case Kind::kSet:
      return "set";
    case Kind::kDict:
      return "dict";
    case Kind::kArray: {
      std::string s = "numpy array " + descr + " (";
      for (size_t i = 0; i < shape.size(); ++i) s += (i ? ", " : "") + std::to_string(shape[i]);
      return s + (shape.size() == 1 ? ",)" : ")");
    }
    case Kind::kDType:
      return "numpy dtype " + descr;
    case Kind::kGlobal:
      return "global " + text;
  }
  return "?";
}

namespace {

// Opcodes (pickletools.py).
enum Op : uint8_t {
  MARK = '(',
  STOP = '.',
  POP = '0',
  POP_MARK = '1',
  DUP = '2',
  BININT = 'J',
  BININT1 = 'K',
  BININT2 = 'M',
  NONE = 'N',
  BINFLOAT = 'G',
  BINSTRING = 'T',
  SHORT_BINSTRING = 'U',
  BINUNICODE = 'X',
  BINBYTES = 'B',
  SHORT_BINBYTES = 'C',
  EMPTY_LIST = ']',
  APPEND = 'a',
  APPENDS = 'e',
  LIST = 'l',
  EMPTY_TUPLE = ')',
  TUPLE = 't',
  EMPTY_DICT = '}',
  DICT = 'd',
  SETITEM = 's',
  SETITEMS = 'u',
  BINGET = 'h',
  LONG_BINGET = 'j',
  BINPUT = 'q',
  LONG_BINPUT = 'r',
  GLOBAL = 'c',
  REDUCE = 'R',
  BUILD = 'b',
  PROTO = 0x80,
  LONG1 = 0x8a,
  LONG4 = 0x8b,
  TUPLE1 = 0x85,
  TUPLE2 = 0x86,
  TUPLE3 = 0x87,
  NEWTRUE = 0x88,
  NEWFALSE = 0x89,
  SHORT_BINUNICODE = 0x8c,
  BINUNICODE8 = 0x8d,
  BINBYTES8 = 0x8e,
  EMPTY_SET = 0x8f,
  ADDITEMS = 0x90,
  FROZENSET = 0x91,
  STACK_GLOBAL = 0x93,
  MEMOIZE = 0x94,
  FRAME = 0x95,
  BYTEARRAY8 = 0x96,
};

/// The callables the reader knows, by what they build.
enum class Callable { kReconstruct, kNdarray, kDtype, kScalar, kFromBuffer, kEncode, kOrderedDict };

std::optional<Callable> allowed_global(const std::string& module, const std::string& name) {
  const bool np_core = module == "numpy.core.multiarray" || module == "numpy._core.multiarray";
  const bool np_numeric = module == "numpy.core.numeric" || module == "numpy._core.numeric";
  if (np_core && name == "_reconstruct") return Callable::kReconstruct;
  if (np_core && name == "scalar") return Callable::kScalar;
  if (np_numeric && name == "_frombuffer") return Callable::kFromBuffer;
  if (module == "numpy" && name == "ndarray") return Callable::kNdarray;
  if (module == "numpy" && name == "dtype") return Callable::kDtype;
  if (module == "_codecs" && name == "encode") return Callable::kEncode;
  if (module == "collections" && name == "OrderedDict") return Callable::kOrderedDict;
  return std::nullopt;
}

class Parser {
 public:
  Parser(std::span<const uint8_t> bytes, const std::string& origin, Limits limits)
      : b_(bytes), origin_(origin), limits_(limits) {}

  Result<Document> run() {
    while (true) {
      if (pos_ >= b_.size()) return fail("ends without STOP (truncated)");
      op_at_ = pos_;
      op_ = b_[pos_++];
      if (op_ == STOP) {
        if (stack_.size() != 1 || !marks_.empty())
          return fail("STOP with " + std::to_string(stack_.size()) + " values on the stack");
        doc_.root = stack_.back();
        return std::move(doc_);
      }
      if (Status s = step(); !s.ok()) return s;
    }
  }

 private:
  // --- Errors and input --------------------------------------------------------------------
  Status fail(const std::string& what) const {
    char where[64];
    std::snprintf(where, sizeof where, "pickle byte %zu (opcode 0x%02x): ", op_at_, op_);
    return make_error(StatusCode::kCorrupt, origin_ + ": " + where + what);
  }
  bool take(size_t n, const uint8_t*& p) {
    if (n > b_.size() - pos_) return false;
    p = b_.data() + pos_;
    pos_ += n;
    return true;
  }
  template <class T>
  bool take_le(T& v) {
    const uint8_t* p = nullptr;
    if (!take(sizeof(T), p)) return false;
    std::memcpy(&v, p, sizeof(T));  // little-endian host (formats/src/npy.cpp asserts it)
    return true;
  }

  // --- Objects -----------------------------------------------------------------------------
  Object* make(Kind kind) {
    if (doc_.arena.size() >= limits_.max_objects) return nullptr;
    doc_.arena.push_back(std::make_unique<Object>());
    doc_.arena.back()->kind = kind;
    return doc_.arena.back().get();
  }
  Status push_new(Object* o) {
    if (!o) return fail("more than " + std::to_string(limits_.max_objects) + " objects");
    stack_.push_back(o);
    return OkStatus();
  }
  /// Pops the values above the topmost mark.
  Result<std::vector<Object*>> pop_mark() {
    if (marks_.empty()) return fail("no MARK on the stack");
    const size_t m = marks_.back();
    marks_.pop_back();
    std::vector<Object*> items(stack_.begin() + static_cast<std::ptrdiff_t>(m), stack_.end());
    stack_.resize(m);
    return items;
  }
  Object* top(size_t depth = 0) const {
    const size_t floor = marks_.empty() ? 0 : marks_.back();
    return stack_.size() > floor + depth ? stack_[stack_.size() - 1 - depth] : nullptr;
  }
  Result<Object*> pop() {
    Object* o = top();
    if (!o) return fail("stack underflow");
    stack_.pop_back();
    return o;
  }
  Status push_string(Kind kind, size_t n) {
    const uint8_t* p = nullptr;
    if (!take(n, p)) return fail("string of " + std::to_string(n) + " bytes runs past the end");
    Object* o = make(kind);
    if (o) o->text.assign(reinterpret_cast<const char*>(p), n);
    return push_new(o);
  }
  Status push_int(int64_t v) {
    Object* o = make(Kind::kInt);
    if (o) o->integer = v;
    return push_new(o);
  }
  /// An integer operand of type T, pushed.
  template <class T>
  Status read_int() {
    T v = 0;
    return take_le(v) ? push_int(v) : fail("truncated");
  }
  /// A memo index operand of type T, passed to `op`.
  template <class T>
  Status with_index(Status (Parser::*op)(uint64_t)) {
    T i = 0;
    return take_le(i) ? (this->*op)(i) : fail("truncated");
  }
  Status memo_put(uint64_t index) {
    Object* o = top();
    if (!o) return fail("memo put with an empty stack");
    memo_[index] = o;
    return OkStatus();
  }
  Status memo_get(uint64_t index) {
    auto it = memo_.find(index);
    if (it == memo_.end()) return fail("memo entry " + std::to_string(index) + " is not set");
    stack_.push_back(it->second);
    return OkStatus();
  }

  // --- Opcodes -----------------------------------------------------------------------------
  Status step() {
    switch (op_) {
      case PROTO: {
        uint8_t v = 0;
        if (!take_le(v)) return fail("truncated");
        if (v > 5) return fail("protocol " + std::to_string(v) + " is newer than 5");
        return OkStatus();
      }
      case FRAME: {
        uint64_t n = 0;
        return take_le(n) ? OkStatus() : fail("truncated");
      }
      case MARK:
        marks_.push_back(stack_.size());
        return OkStatus();
      case POP:
        if (top()) {
          stack_.pop_back();
        } else if (!marks_.empty() && marks_.back() == stack_.size()) {
          marks_.pop_back();  // POP of a bare MARK
        } else {
          return fail("stack underflow");
        }
        return OkStatus();
      case POP_MARK: {
        auto items = pop_mark();
        return items.ok() ? OkStatus() : items.status();
      }
      case DUP: {
        Object* o = top();
        if (!o) return fail("stack underflow");
        stack_.push_back(o);
        return OkStatus();
      }
      case NONE:
        return push_new(make(Kind::kNone));
      case NEWTRUE:
      case NEWFALSE: {
        Object* o = make(Kind::kBool);
        if (o) o->boolean = op_ == NEWTRUE;
        return push_new(o);
      }
      case BININT:
        return read_int<int32_t>();
      case BININT1:
        return read_int<uint8_t>();
      case BININT2:
        return read_int<uint16_t>();
      case LONG1:
      case LONG4: {
        uint32_t n = 0;
        if (op_ == LONG1) {
          uint8_t n1 = 0;
          if (!take_le(n1)) return fail("truncated");
          n = n1;
        } else if (!take_le(n)) {
          return fail("truncated");
        }
        if (n > 8) return fail("integer of " + std::to_string(n) + " bytes does not fit int64");
        const uint8_t* p = nullptr;
        if (!take(n, p)) return fail("truncated");
        uint64_t raw = 0;
        for (uint32_t i = 0; i < n; ++i) raw |= uint64_t{p[i]} << (8 * i);
        if (n > 0 && n < 8 && (p[n - 1] & 0x80)) raw |= ~uint64_t{0} << (8 * n);  // sign
        return push_int(static_cast<int64_t>(raw));
      }
      case BINFLOAT: {
        uint64_t raw = 0;
        const uint8_t* p = nullptr;
        if (!take(8, p)) return fail("truncated");
        for (int i = 0; i < 8; ++i) raw = (raw << 8) | p[i];  // big-endian
        Object* o = make(Kind::kFloat);
        if (o) o->real = std::bit_cast<double>(raw);
        return push_new(o);
      }
      case SHORT_BINUNICODE:
      case SHORT_BINBYTES:
      case SHORT_BINSTRING: {
        uint8_t n = 0;
        if (!take_le(n)) return fail("truncated");
        return push_string(op_ == SHORT_BINUNICODE ? Kind::kStr : Kind::kBytes, n);
      }
      case BINUNICODE:
      case BINBYTES:
      case BINSTRING: {
        uint32_t n = 0;
        if (!take_le(n)) return fail("truncated");
        if (op_ == BINSTRING && n > uint32_t(std::numeric_limits<int32_t>::max()))
          return fail("negative string length");
        return push_string(op_ == BINUNICODE ? Kind::kStr : Kind::kBytes, n);
      }
      case BINUNICODE8:
      case BINBYTES8:
      case BYTEARRAY8: {
        uint64_t n = 0;
        if (!take_le(n)) return fail("truncated");
        if (n > b_.size()) return fail("string longer than the pickle");
        return push_string(op_ == BINUNICODE8 ? Kind::kStr : Kind::kBytes, static_cast<size_t>(n));
      }
      case EMPTY_LIST:
        return push_new(make(Kind::kList));
      case EMPTY_TUPLE:
        return push_new(make(Kind::kTuple));
      case EMPTY_DICT:
        return push_new(make(Kind::kDict));
      case EMPTY_SET:
        return push_new(make(Kind::kSet));
      case LIST:
      case TUPLE:
      case FROZENSET:
      case DICT: {
        auto items = pop_mark();
        if (!items.ok()) return items.status();
        Object* o = make(op_ == LIST    ? Kind::kList
                         : op_ == TUPLE ? Kind::kTuple
                         : op_ == DICT  ? Kind::kDict
                                        : Kind::kSet);
        if (o && op_ == DICT) {
          if (items->size() % 2) return fail("DICT with an odd number of items");
          for (size_t i = 0; i < items->size(); i += 2)
            o->entries.emplace_back((*items)[i], (*items)[i + 1]);
        } else if (o) {
          o->items.assign(items->begin(), items->end());
        }
        return push_new(o);
      }
      case TUPLE1:
      case TUPLE2:
      case TUPLE3: {
        const size_t n = op_ - TUPLE1 + 1;
        Object* t = make(Kind::kTuple);
        if (!t) return push_new(t);
        t->items.resize(n);
        for (size_t i = n; i-- > 0;) {
          auto v = pop();
          if (!v.ok()) return v.status();
          t->items[i] = *v;
        }
        return push_new(t);
      }
      case APPEND:
      case APPENDS:
      case ADDITEMS: {
        std::vector<Object*> items;
        if (op_ == APPEND) {
          auto v = pop();
          if (!v.ok()) return v.status();
          items.push_back(*v);
        } else {
          auto v = pop_mark();
          if (!v.ok()) return v.status();
          items = std::move(*v);
        }
        Object* target = top();
        const Kind want = op_ == ADDITEMS ? Kind::kSet : Kind::kList;
        if (!target || target->kind != want)
          return fail(std::string(op_ == ADDITEMS ? "ADDITEMS" : "APPEND") + " to " +
                      (target ? target->describe() : "nothing"));
        target->items.insert(target->items.end(), items.begin(), items.end());
        return OkStatus();
      }
      case SETITEM:
      case SETITEMS: {
        std::vector<Object*> items;
        if (op_ == SETITEM) {
          auto v = pop(), k = pop();
          if (!v.ok() || !k.ok()) return fail("stack underflow");
          items = {*k, *v};
        } else {
          auto v = pop_mark();
          if (!v.ok()) return v.status();
          items = std::move(*v);
        }
        Object* d = top();
        if (!d || d->kind != Kind::kDict)
          return fail("SETITEM on " + (d ? d->describe() : std::string("nothing")));
        if (items.size() % 2) return fail("SETITEMS with an odd number of items");
        // Repeated keys are kept; get() returns the last, as Python's dict would hold it.
        // (Replacing here would make a dict of n keys cost n^2.)
        for (size_t i = 0; i < items.size(); i += 2)
          d->entries.emplace_back(items[i], items[i + 1]);
        return OkStatus();
      }
      case BINPUT:
        return with_index<uint8_t>(&Parser::memo_put);
      case LONG_BINPUT:
        return with_index<uint32_t>(&Parser::memo_put);
      case MEMOIZE:
        return memo_put(memo_.size());
      case BINGET:
        return with_index<uint8_t>(&Parser::memo_get);
      case LONG_BINGET:
        return with_index<uint32_t>(&Parser::memo_get);
      case GLOBAL: {
        std::string module, name;
        if (!line(module) || !line(name)) return fail("GLOBAL without two lines");
        return push_global(module, name);
      }
      case STACK_GLOBAL: {
        auto name = pop(), module = pop();
        if (!name.ok() || !module.ok()) return fail("stack underflow");
        if ((*name)->kind != Kind::kStr || (*module)->kind != Kind::kStr)
          return fail("STACK_GLOBAL needs two strings");
        return push_global((*module)->text, (*name)->text);
      }
      case REDUCE: {
        auto args = pop(), callable = pop();
        if (!args.ok() || !callable.ok()) return fail("stack underflow");
        return reduce(*callable, *args);
      }
      case BUILD: {
        auto state = pop();
        if (!state.ok()) return state.status();
        Object* target = top();
        if (!target) return fail("stack underflow");
        return build(target, *state);
      }
    }
    return fail("opcode not supported by pmp's pickle reader (only plain data and numpy arrays)");
  }

  bool line(std::string& out) {
    const size_t end = pos_ + std::min<size_t>(b_.size() - pos_, 4096);
    for (size_t i = pos_; i < end; ++i)
      if (b_[i] == '\n') {
        out.assign(reinterpret_cast<const char*>(b_.data() + pos_), i - pos_);
        pos_ = i + 1;
        return true;
      }
    return false;
  }

  Status push_global(const std::string& module, const std::string& name) {
    if (!allowed_global(module, name))
      return fail("refusing global '" + module + "." + name +
                  "': pmp reads only plain data and numpy arrays from pickles");
    Object* g = make(Kind::kGlobal);
    if (g) g->text = module + "." + name;
    return push_new(g);
  }

  static std::optional<Callable> callable_of(const Object* o) {
    if (o->kind != Kind::kGlobal) return std::nullopt;
    const size_t dot = o->text.rfind('.');
    return allowed_global(o->text.substr(0, dot), o->text.substr(dot + 1));
  }

  /// A dtype from its NumPy string without byte order ("f4", "O8", "u1") or with one ("<f4").
  static std::string descr_from(const std::string& s, char order) {
    if (s.empty()) return s;
    if (s[0] == '<' || s[0] == '>' || s[0] == '|' || s[0] == '=') return s;
    if (s[0] == 'O') return "|O";
    return std::string(1, order) + s;
  }

  Status check_array(const Object* a) {
    if (a->descr == "|O") {
      uint64_t n = 1;
      for (int64_t d : a->shape) n *= uint64_t(d);
      if (n != a->items.size())
        return fail("object array of " + std::to_string(n) + " elements holds " +
                    std::to_string(a->items.size()));
      return OkStatus();
    }
    auto v = formats::make_npy_view(
        a->descr, a->shape, a->fortran_order,
        {reinterpret_cast<const uint8_t*>(a->data.data()), a->data.size()}, "array");
    return v.ok() ? OkStatus() : fail(v.status().message);
  }

  Result<std::vector<int64_t>> shape_of(const Object* t) {
    if (t->kind != Kind::kTuple && t->kind != Kind::kList) return fail("shape is not a tuple");
    std::vector<int64_t> shape;
    for (const Object* d : t->items) {
      if (d->kind != Kind::kInt || d->integer < 0) return fail("shape holds a non-integer");
      shape.push_back(d->integer);
    }
    // Overflow of the element count is checked by make_npy_view; bound it here for objects.
    uint64_t n = 1;
    for (int64_t d : shape) {
      if (d && n > (uint64_t{1} << 40) / uint64_t(d)) return fail("shape is too large");
      n *= uint64_t(d);
    }
    return shape;
  }

  Status reduce(Object* callable, Object* args) {
    const auto what = callable_of(callable);
    if (!what) return fail("REDUCE of " + callable->describe());
    if (args->kind != Kind::kTuple) return fail("REDUCE arguments are not a tuple");
    const auto& a = args->items;
    auto arg_count = [&](size_t lo, size_t hi) {
      return a.size() >= lo && a.size() <= hi
                 ? OkStatus()
                 : fail(callable->text + " called with " + std::to_string(a.size()) + " arguments");
    };
    switch (*what) {
      case Callable::kReconstruct: {
        PMP_RETURN_IF_ERROR(arg_count(3, 3));
        if (callable_of(a[0]) != Callable::kNdarray)
          return fail("_reconstruct of something other than numpy.ndarray");
        return push_new(make(Kind::kArray));  // its state comes with BUILD
      }
      case Callable::kDtype: {
        PMP_RETURN_IF_ERROR(arg_count(1, 3));
        if (a[0]->kind != Kind::kStr) return fail("numpy.dtype of a non-string");
        Object* d = make(Kind::kDType);
        if (d) d->descr = descr_from(a[0]->text, '|');  // byte order comes with BUILD
        return push_new(d);
      }
      case Callable::kScalar: {
        PMP_RETURN_IF_ERROR(arg_count(2, 2));
        if (a[0]->kind != Kind::kDType || a[1]->kind != Kind::kBytes)
          return fail("numpy scalar needs a dtype and bytes");
        auto v = formats::make_npy_view(
            a[0]->descr, {}, false,
            {reinterpret_cast<const uint8_t*>(a[1]->text.data()), a[1]->text.size()}, "scalar");
        if (!v.ok()) return fail(v.status().message);
        Object* o = nullptr;
        if (v->kind == 'f') {
          o = make(Kind::kFloat);
          if (o && !formats::npy_convert(*v, formats::DType::kFloat64, &o->real, 8, "scalar").ok())
            return fail("bad float scalar");
        } else if (v->kind == 'b' || v->kind == 'i' || v->kind == 'u') {
          o = make(v->kind == 'b' ? Kind::kBool : Kind::kInt);
          if (o && !formats::npy_convert(*v, formats::DType::kInt64, &o->integer, 8, "scalar").ok())
            return fail("integer scalar does not fit int64");
          if (o) o->boolean = o->integer != 0;
        } else {
          return fail("numpy scalar of dtype " + v->descr);
        }
        return push_new(o);
      }
      case Callable::kFromBuffer: {
        PMP_RETURN_IF_ERROR(arg_count(4, 4));
        if (a[0]->kind != Kind::kBytes || a[1]->kind != Kind::kDType || a[3]->kind != Kind::kStr)
          return fail("_frombuffer needs bytes, a dtype, a shape and an order");
        auto shape = shape_of(a[2]);
        if (!shape.ok()) return shape.status();
        Object* o = make(Kind::kArray);
        if (!o) return push_new(o);
        o->descr = a[1]->descr;
        o->shape = std::move(*shape);
        o->fortran_order = a[3]->text == "F";
        o->data = a[0]->text;
        o->built = true;
        PMP_RETURN_IF_ERROR(check_array(o));
        return push_new(o);
      }
      case Callable::kEncode: {
        // Protocol 2 writes bytes as _codecs.encode(<latin-1 text>, 'latin1').
        PMP_RETURN_IF_ERROR(arg_count(1, 2));
        if (a[0]->kind != Kind::kStr) return fail("_codecs.encode of a non-string");
        if (a.size() == 2 &&
            (a[1]->kind != Kind::kStr || (a[1]->text != "latin1" && a[1]->text != "latin-1")))
          return fail("_codecs.encode with an encoding other than latin1");
        Object* o = make(Kind::kBytes);
        if (!o) return push_new(o);
        const std::string& s = a[0]->text;  // UTF-8 of code points 0..255
        for (size_t i = 0; i < s.size(); ++i) {
          const auto c = static_cast<uint8_t>(s[i]);
          if (c < 0x80) {
            o->text.push_back(static_cast<char>(c));
          } else if ((c == 0xC2 || c == 0xC3) && i + 1 < s.size()) {
            o->text.push_back(static_cast<char>(((c & 0x03) << 6) | (s[++i] & 0x3F)));
          } else {
            return fail("_codecs.encode: text is not latin-1");
          }
        }
        return push_new(o);
      }
      case Callable::kOrderedDict:
        if (!a.empty()) return fail("OrderedDict with arguments");
        return push_new(make(Kind::kDict));
      case Callable::kNdarray:
        break;
    }
    return fail("REDUCE of " + callable->text + " is not supported");
  }

  Status build(Object* target, Object* state) {
    if (target->built) return fail("BUILD applied twice to " + target->describe());
    if (target->kind == Kind::kDType) {
      // (version, byteorder, subarray, names, fields, elsize, alignment, flags[, metadata])
      if (state->kind != Kind::kTuple || state->items.size() < 5 ||
          state->items[1]->kind != Kind::kStr)
        return fail("unexpected numpy dtype state");
      for (size_t i = 2; i <= 4; ++i)
        if (state->items[i]->kind != Kind::kNone)
          return fail("structured and sub-array dtypes are not supported");
      const std::string& order = state->items[1]->text;
      if (order.size() != 1) return fail("bad dtype byte order");
      if (target->descr.size() > 1 && target->descr[0] == '|' && target->descr != "|O")
        target->descr[0] = order[0] == '=' ? '<' : order[0];
      target->built = true;
      return OkStatus();
    }
    if (target->kind == Kind::kArray) {
      // (version, shape, dtype, is_fortran, data) or the older form without the version.
      if (state->kind != Kind::kTuple || (state->items.size() != 5 && state->items.size() != 4))
        return fail("unexpected numpy array state");
      const size_t o = state->items.size() - 4;
      const Object* dtype = state->items[o + 1];
      const Object* fortran = state->items[o + 2];
      const Object* data = state->items[o + 3];
      if (dtype->kind != Kind::kDType || fortran->kind != Kind::kBool)
        return fail("unexpected numpy array state");
      auto shape = shape_of(state->items[o]);
      if (!shape.ok()) return shape.status();
      target->descr = dtype->descr;
      target->shape = std::move(*shape);
      target->fortran_order = fortran->boolean;
      if (target->descr == "|O") {
        if (data->kind != Kind::kList) return fail("object array data is not a list");
        target->items = data->items;
      } else {
        if (data->kind != Kind::kBytes) return fail("numeric array data is not bytes");
        target->data = data->text;
      }
      target->built = true;
      return check_array(target);
    }
    return fail("BUILD of " + target->describe() + " is not supported");
  }

  std::span<const uint8_t> b_;
  const std::string& origin_;
  Limits limits_;
  size_t pos_ = 0, op_at_ = 0;
  uint8_t op_ = 0;
  std::vector<Object*> stack_;
  std::vector<size_t> marks_;
  std::map<uint64_t, Object*> memo_;
  Document doc_;
};

}  // namespace

Result<Document> parse(std::span<const uint8_t> bytes, const std::string& origin, Limits limits) {
  return Parser(bytes, origin, limits).run();
}

}  // namespace pmp::ingest::pickle
