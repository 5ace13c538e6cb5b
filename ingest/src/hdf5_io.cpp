#include "hdf5_io.hpp"

#include <algorithm>
#include <cstring>

#include "pmp/core/text.hpp"

namespace pmp::ingest::h5 {

namespace {

/// libhdf5 prints its error stack to stderr unless told not to; the setting is per thread in
/// a thread-safe build, so every entry point calls this.
void quiet() {
  thread_local bool done = false;
  if (!done) {
    H5Eset_auto2(H5E_DEFAULT, nullptr, nullptr);
    done = true;
  }
}

/// The innermost message of libhdf5's current error stack, e.g. "truncated file: eof = ...".
std::string hdf5_reason() {
  std::string reason;
  H5Ewalk2(
      H5E_DEFAULT, H5E_WALK_UPWARD,
      [](unsigned n, const H5E_error2_t* e, void* data) -> herr_t {
        if (n == 0 && e->desc) *static_cast<std::string*>(data) = e->desc;
        return 0;
      },
      &reason);
  H5Eclear2(H5E_DEFAULT);
  return reason.empty() ? "" : " (libhdf5: " + reason + ")";
}

Status fail(StatusCode code, const std::string& where, const std::string& what) {
  return make_error(code, where + ": " + what + hdf5_reason());
}

Kind kind_of(hid_t type) {
  switch (H5Tget_class(type)) {
    case H5T_INTEGER:
      return H5Tget_sign(type) == H5T_SGN_NONE ? Kind::kUnsignedInt : Kind::kSignedInt;
    case H5T_FLOAT:
      return Kind::kFloat;
    case H5T_ENUM:
      // NumPy bools are stored by h5py as an int8 enum {FALSE, TRUE}.
      return H5Tget_nmembers(type) == 2 && H5Tget_size(type) == 1 ? Kind::kBool : Kind::kOther;
    case H5T_STRING:
      return Kind::kString;
    default:
      return Kind::kOther;
  }
}

const char* kind_name(Kind kind) {
  switch (kind) {
    case Kind::kUnsignedInt:
      return "unsigned integer";
    case Kind::kSignedInt:
      return "signed integer";
    case Kind::kFloat:
      return "float";
    case Kind::kBool:
      return "bool";
    case Kind::kString:
      return "string";
    case Kind::kOther:
      break;
  }
  return "other";
}

/// Shape of a dataspace; nullopt for a null dataspace or an error.
std::optional<std::vector<int64_t>> shape_of(hid_t space) {
  const H5S_class_t cls = H5Sget_simple_extent_type(space);
  if (cls == H5S_SCALAR) return std::vector<int64_t>{};
  if (cls != H5S_SIMPLE) return std::nullopt;
  const int rank = H5Sget_simple_extent_ndims(space);
  if (rank < 0 || rank > H5S_MAX_RANK) return std::nullopt;
  std::vector<hsize_t> dims(static_cast<size_t>(rank));
  if (H5Sget_simple_extent_dims(space, dims.data(), nullptr) < 0) return std::nullopt;
  std::vector<int64_t> shape;
  for (hsize_t d : dims) {
    if (d > static_cast<hsize_t>(INT64_MAX / 2)) return std::nullopt;
    shape.push_back(static_cast<int64_t>(d));
  }
  return shape;
}

template <class T>
hid_t memory_type_of();
template <>
hid_t memory_type_of<uint8_t>() {
  return H5T_NATIVE_UINT8;
}
template <>
hid_t memory_type_of<int64_t>() {
  return H5T_NATIVE_INT64;
}
template <>
hid_t memory_type_of<float>() {
  return H5T_NATIVE_FLOAT;
}
template <>
hid_t memory_type_of<double>() {
  return H5T_NATIVE_DOUBLE;
}

/// Largest whole-dataset read: guards against absurd extents in a damaged file.
constexpr int64_t kMaxReadElements = int64_t{1} << 30;

}  // namespace

Id::~Id() {
  if (id_ >= 0) H5Idec_ref(id_);
}

Id& Id::operator=(Id&& other) noexcept {
  if (this != &other) {
    if (id_ >= 0) H5Idec_ref(id_);
    id_ = other.id_;
    other.id_ = H5I_INVALID_HID;
  }
  return *this;
}

std::string DatasetInfo::dtype_name() const {
  const std::string bits = std::to_string(element_bytes * 8);
  switch (kind) {
    case Kind::kUnsignedInt:
      return "uint" + bits;
    case Kind::kSignedInt:
      return "int" + bits;
    case Kind::kFloat:
      return "float" + bits;
    case Kind::kBool:
      return "bool";
    case Kind::kString:
      return "string";
    case Kind::kOther:
      break;
  }
  return "non-numeric type";
}

std::string DatasetInfo::shape_text() const { return pmp::shape_text(shape); }

int64_t DatasetInfo::row_elements() const {
  int64_t n = 1;
  for (size_t i = 1; i < shape.size(); ++i) n *= shape[i];
  return n;
}

Status Dataset::expect(std::initializer_list<Kind> kinds, const std::vector<int64_t>& shape,
                       const std::string& what) const {
  bool kind_ok = std::find(kinds.begin(), kinds.end(), info_.kind) != kinds.end();
  bool shape_ok = shape.size() == info_.shape.size();
  for (size_t i = 0; shape_ok && i < shape.size(); ++i)
    shape_ok = shape[i] < 0 || shape[i] == info_.shape[i];
  if (kind_ok && shape_ok) return OkStatus();
  std::string expected;
  for (Kind k : kinds) expected += (expected.empty() ? "" : " or ") + std::string(kind_name(k));
  expected += " [";
  for (size_t i = 0; i < shape.size(); ++i)
    expected += (i ? "," : "") + (shape[i] < 0 ? std::string("*") : std::to_string(shape[i]));
  expected += "]";
  return make_error(StatusCode::kCorrupt, where_ + ": expected " + what + " (" + expected +
                                              "), found " + info_.dtype_name() + " " +
                                              info_.shape_text());
}

Status Dataset::read_rows(int64_t begin, int64_t end, hid_t memory_type, void* out,
                          size_t out_bytes) const {
  quiet();
  const int64_t rows = this->rows();
  if (begin < 0 || end < begin || end > rows)
    return make_error(StatusCode::kInvalidArgument,
                      where_ + ": rows [" + std::to_string(begin) + ", " + std::to_string(end) +
                          ") outside the dataset's " + std::to_string(rows));
  const int64_t elements = (end - begin) * info_.row_elements();
  // A bool (enum) dataset is read in its own type: libhdf5 has no enum-to-integer conversion.
  Id native;
  if (info_.kind == Kind::kBool) {
    Id file_type(H5Dget_type(id_.get()));
    native = Id(H5Tget_native_type(file_type.get(), H5T_DIR_ASCEND));
    if (!native.valid() || H5Tget_class(memory_type) != H5T_INTEGER ||
        H5Tget_size(memory_type) != 1)
      return fail(StatusCode::kCorrupt, where_, "bool data can only be read as bytes");
    memory_type = native.get();
  }
  const size_t element_size = H5Tget_size(memory_type);
  if (out_bytes != static_cast<size_t>(elements) * element_size)
    return make_error(StatusCode::kInvalidArgument, where_ + ": read buffer of " +
                                                        std::to_string(out_bytes) + " bytes for " +
                                                        std::to_string(elements) + " elements");
  if (elements == 0) return OkStatus();
  Id file_space(H5Dget_space(id_.get()));
  if (!file_space.valid()) return fail(StatusCode::kCorrupt, where_, "cannot read the dataspace");
  // The memory space has the selection's shape: libhdf5 then copies whole chunk rows instead
  // of iterating element by element (a 1-D memory space is several times slower).
  std::vector<hsize_t> count(info_.shape.begin(), info_.shape.end());
  if (!count.empty()) {
    std::vector<hsize_t> start(count.size(), 0);
    start[0] = static_cast<hsize_t>(begin);
    count[0] = static_cast<hsize_t>(end - begin);
    if (H5Sselect_hyperslab(file_space.get(), H5S_SELECT_SET, start.data(), nullptr, count.data(),
                            nullptr) < 0)
      return fail(StatusCode::kCorrupt, where_, "cannot select rows");
  }
  Id memory_space(count.empty()
                      ? H5Screate(H5S_SCALAR)
                      : H5Screate_simple(static_cast<int>(count.size()), count.data(), nullptr));
  if (H5Dread(id_.get(), memory_type, memory_space.get(), file_space.get(), H5P_DEFAULT, out) < 0)
    return fail(StatusCode::kCorrupt, where_,
                "cannot read rows [" + std::to_string(begin) + ", " + std::to_string(end) +
                    ") (truncated or damaged file?)");
  return OkStatus();
}

template <class T>
Result<std::vector<T>> Dataset::read_all() const {
  int64_t elements = 1;
  for (int64_t d : info_.shape) {
    if (d != 0 && elements > kMaxReadElements / d)
      return make_error(StatusCode::kCorrupt,
                        where_ + ": implausibly large dataset " + info_.shape_text());
    elements *= d;
  }
  std::vector<T> out(static_cast<size_t>(elements));
  PMP_RETURN_IF_ERROR(
      read_rows(0, rows(), memory_type_of<T>(), out.data(), out.size() * sizeof(T)));
  return out;
}

template Result<std::vector<uint8_t>> Dataset::read_all<uint8_t>() const;
template Result<std::vector<int64_t>> Dataset::read_all<int64_t>() const;
template Result<std::vector<float>> Dataset::read_all<float>() const;
template Result<std::vector<double>> Dataset::read_all<double>() const;

Result<std::vector<std::string>> Dataset::read_strings() const {
  quiet();
  if (info_.kind != Kind::kString || info_.shape.size() != 1)
    return make_error(StatusCode::kCorrupt, where_ + ": expected a list of strings, found " +
                                                info_.dtype_name() + " " + info_.shape_text());
  const auto n = static_cast<size_t>(info_.shape[0]);
  if (info_.shape[0] > kMaxReadElements)
    return make_error(StatusCode::kCorrupt, where_ + ": implausibly many strings");
  Id type(H5Dget_type(id_.get()));
  Id memory(H5Tcopy(H5T_C_S1));
  H5Tset_cset(memory.get(), H5Tget_cset(type.get()));
  std::vector<std::string> out;
  if (H5Tis_variable_str(type.get()) > 0) {
    H5Tset_size(memory.get(), H5T_VARIABLE);
    std::vector<char*> texts(n, nullptr);
    if (n > 0 && H5Dread(id_.get(), memory.get(), H5S_ALL, H5S_ALL, H5P_DEFAULT, texts.data()) < 0)
      return fail(StatusCode::kCorrupt, where_, "cannot read the strings");
    for (char* t : texts) {
      out.emplace_back(t ? t : "");
      H5free_memory(t);
    }
    return out;
  }
  const size_t size = info_.element_bytes;
  if (size == 0 || size > (size_t{1} << 20))
    return make_error(StatusCode::kCorrupt, where_ + ": implausible string size");
  H5Tset_size(memory.get(), size);
  H5Tset_strpad(memory.get(), H5T_STR_NULLPAD);
  std::string buffer(n * size, '\0');
  if (n > 0 && H5Dread(id_.get(), memory.get(), H5S_ALL, H5S_ALL, H5P_DEFAULT, buffer.data()) < 0)
    return fail(StatusCode::kCorrupt, where_, "cannot read the strings");
  for (size_t i = 0; i < n; ++i) {
    std::string s = buffer.substr(i * size, size);
    out.push_back(s.substr(0, s.find('\0')));
  }
  return out;
}

Result<File> File::open(const std::filesystem::path& path) {
  quiet();
  File f;
  f.origin_ = path.string();
  std::error_code ec;
  if (!std::filesystem::is_regular_file(path, ec))
    return make_error(StatusCode::kNotFound, f.origin_ + ": no such file");
  f.id_ = Id(H5Fopen(f.origin_.c_str(), H5F_ACC_RDONLY, H5P_DEFAULT));
  if (!f.id_.valid())
    return fail(StatusCode::kCorrupt, f.origin_,
                "cannot open as HDF5 (truncated, damaged or not an HDF5 file)");
  return f;
}

bool File::exists(const std::string& path) const {
  quiet();
  // H5Lexists needs every intermediate link to exist, so check the components in turn.
  size_t pos = 0;
  while (pos != std::string::npos) {
    pos = path.find('/', pos + 1);
    const std::string prefix = path.substr(0, pos);
    if (prefix.empty() || prefix == "/") continue;
    if (H5Lexists(id_.get(), prefix.c_str(), H5P_DEFAULT) <= 0) {
      H5Eclear2(H5E_DEFAULT);
      return false;
    }
  }
  return true;
}

bool File::is_group(const std::string& path) const {
  if (!exists(path)) return false;
  H5O_info_t info;
  if (H5Oget_info_by_name(id_.get(), path.c_str(), &info, H5P_DEFAULT) < 0) {
    H5Eclear2(H5E_DEFAULT);
    return false;
  }
  return info.type == H5O_TYPE_GROUP;
}

Result<std::vector<std::string>> File::members(const std::string& group) const {
  quiet();
  if (!is_group(group)) return make_error(StatusCode::kCorrupt, where(group) + ": no such group");
  Id g(H5Gopen2(id_.get(), group.c_str(), H5P_DEFAULT));
  H5G_info_t info;
  if (!g.valid() || H5Gget_info(g.get(), &info) < 0)
    return fail(StatusCode::kCorrupt, where(group), "cannot read the group");
  std::vector<std::string> names;
  for (hsize_t i = 0; i < info.nlinks; ++i) {
    const ssize_t n =
        H5Lget_name_by_idx(g.get(), ".", H5_INDEX_NAME, H5_ITER_INC, i, nullptr, 0, H5P_DEFAULT);
    if (n < 0) return fail(StatusCode::kCorrupt, where(group), "cannot read a member's name");
    std::string name(static_cast<size_t>(n), '\0');
    H5Lget_name_by_idx(g.get(), ".", H5_INDEX_NAME, H5_ITER_INC, i, name.data(),
                       static_cast<size_t>(n) + 1, H5P_DEFAULT);
    names.push_back(std::move(name));
  }
  return names;
}

Result<Dataset> File::dataset(const std::string& path) const {
  quiet();
  Dataset d;
  d.where_ = where(path);
  if (!exists(path)) return make_error(StatusCode::kCorrupt, d.where_ + ": missing");
  d.id_ = Id(H5Dopen2(id_.get(), path.c_str(), H5P_DEFAULT));
  if (!d.id_.valid()) return fail(StatusCode::kCorrupt, d.where_, "not a readable dataset");
  Id type(H5Dget_type(d.id_.get()));
  Id space(H5Dget_space(d.id_.get()));
  if (!type.valid() || !space.valid())
    return fail(StatusCode::kCorrupt, d.where_, "cannot read the type or dataspace");
  d.info_.kind = kind_of(type.get());
  d.info_.element_bytes = H5Tget_size(type.get());
  auto shape = shape_of(space.get());
  if (!shape) return fail(StatusCode::kCorrupt, d.where_, "unreadable or empty dataspace");
  d.info_.shape = std::move(*shape);
  return d;
}

Result<std::optional<std::string>> File::string_attr(const std::string& object,
                                                     const std::string& name) const {
  quiet();
  const std::string at = where(object) + " attribute '" + name + "'";
  if (!exists(object)) return make_error(StatusCode::kCorrupt, where(object) + ": missing");
  const htri_t has = H5Aexists_by_name(id_.get(), object.c_str(), name.c_str(), H5P_DEFAULT);
  if (has < 0) return fail(StatusCode::kCorrupt, at, "cannot read");
  if (has == 0) return std::optional<std::string>{};
  Id attr(H5Aopen_by_name(id_.get(), object.c_str(), name.c_str(), H5P_DEFAULT, H5P_DEFAULT));
  Id type(H5Aget_type(attr.get()));
  Id space(H5Aget_space(attr.get()));
  if (!attr.valid() || !type.valid() || !space.valid())
    return fail(StatusCode::kCorrupt, at, "cannot read");
  if (H5Tget_class(type.get()) != H5T_STRING)
    return make_error(StatusCode::kCorrupt, at + ": expected a string");
  if (H5Sget_simple_extent_npoints(space.get()) != 1)
    return make_error(StatusCode::kCorrupt, at + ": expected one string, found an array");
  Id memory(H5Tcopy(H5T_C_S1));
  H5Tset_cset(memory.get(), H5Tget_cset(type.get()));
  std::string value;
  if (H5Tis_variable_str(type.get()) > 0) {
    H5Tset_size(memory.get(), H5T_VARIABLE);
    char* text = nullptr;
    if (H5Aread(attr.get(), memory.get(), &text) < 0)
      return fail(StatusCode::kCorrupt, at, "cannot read");
    if (text) value = text;
    H5free_memory(text);
  } else {
    const size_t size = H5Tget_size(type.get());
    if (size == 0 || size > (size_t{1} << 30))
      return make_error(StatusCode::kCorrupt, at + ": implausible string size");
    H5Tset_size(memory.get(), size);
    H5Tset_strpad(memory.get(), H5T_STR_NULLPAD);
    std::string buffer(size, '\0');
    if (H5Aread(attr.get(), memory.get(), buffer.data()) < 0)
      return fail(StatusCode::kCorrupt, at, "cannot read");
    value = buffer.substr(0, buffer.find('\0'));
  }
  return std::optional<std::string>(std::move(value));
}

Result<std::optional<nlohmann::json>> File::json_attr(const std::string& object,
                                                      const std::string& name) const {
  auto text = string_attr(object, name);
  if (!text.ok()) return text.status();
  if (!*text) return std::optional<nlohmann::json>{};
  auto parsed = nlohmann::json::parse(**text, nullptr, /*allow_exceptions=*/false);
  if (parsed.is_discarded())
    return make_error(StatusCode::kCorrupt,
                      where(object) + " attribute '" + name + "': not valid JSON");
  return std::optional<nlohmann::json>(std::move(parsed));
}

Result<std::optional<double>> File::number_attr(const std::string& object,
                                                const std::string& name) const {
  quiet();
  const std::string at = where(object) + " attribute '" + name + "'";
  if (!exists(object)) return make_error(StatusCode::kCorrupt, where(object) + ": missing");
  const htri_t has = H5Aexists_by_name(id_.get(), object.c_str(), name.c_str(), H5P_DEFAULT);
  if (has < 0) return fail(StatusCode::kCorrupt, at, "cannot read");
  if (has == 0) return std::optional<double>{};
  Id attr(H5Aopen_by_name(id_.get(), object.c_str(), name.c_str(), H5P_DEFAULT, H5P_DEFAULT));
  Id type(H5Aget_type(attr.get()));
  Id space(H5Aget_space(attr.get()));
  if (!attr.valid() || !type.valid() || !space.valid())
    return fail(StatusCode::kCorrupt, at, "cannot read");
  if (H5Sget_simple_extent_npoints(space.get()) != 1)
    return make_error(StatusCode::kCorrupt, at + ": expected one number, found an array");
  const Kind kind = kind_of(type.get());
  if (kind == Kind::kBool) {
    int8_t value = 0;
    Id native(H5Tget_native_type(type.get(), H5T_DIR_ASCEND));
    if (H5Aread(attr.get(), native.get(), &value) < 0)
      return fail(StatusCode::kCorrupt, at, "cannot read");
    return std::optional<double>(value != 0 ? 1.0 : 0.0);
  }
  if (kind != Kind::kFloat && kind != Kind::kSignedInt && kind != Kind::kUnsignedInt)
    return make_error(StatusCode::kCorrupt, at + ": expected a number or bool");
  double value = 0;
  if (H5Aread(attr.get(), H5T_NATIVE_DOUBLE, &value) < 0)
    return fail(StatusCode::kCorrupt, at, "cannot read");
  return std::optional<double>(value);
}

void sort_numerically(std::vector<std::string>& names, const std::string& prefix) {
  auto number = [&](const std::string& s) -> std::optional<long long> {
    if (s.size() <= prefix.size() || s.compare(0, prefix.size(), prefix) != 0) return {};
    long long v = 0;
    size_t i = prefix.size();
    for (; i < s.size() && s[i] >= '0' && s[i] <= '9'; ++i) {
      if (v > (INT64_MAX - 9) / 10) return {};
      v = v * 10 + (s[i] - '0');
    }
    if (i == prefix.size()) return {};
    return v;
  };
  std::stable_sort(names.begin(), names.end(), [&](const std::string& a, const std::string& b) {
    const auto na = number(a), nb = number(b);
    if (na && nb) return *na != *nb ? *na < *nb : a < b;
    if (na || nb) return na.has_value();
    return a < b;
  });
}

}  // namespace pmp::ingest::h5
