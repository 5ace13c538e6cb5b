// .npy reading and writing, including round trips through NumPy itself when it is installed.
#include "pmp/formats/npy.hpp"

#include <gtest/gtest.h>
#include <unistd.h>

#include <cstdint>
#include <cstdio>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <optional>
#include <random>
#include <sstream>
#include <string>
#include <vector>

#include "pmp/formats/codec.hpp"
#include "test_support.hpp"

namespace pmp::formats {
namespace {

namespace fs = std::filesystem;

class NpyTest : public ::testing::Test {
 protected:
  void SetUp() override {
    std::random_device rd;
    dir_ = fs::temp_directory_path() /
           ("pmp-npy-test-" + std::to_string(::getpid()) + "-" + std::to_string(rd()));
    fs::create_directories(dir_);
  }
  void TearDown() override {
    std::error_code ec;
    fs::remove_all(dir_, ec);
  }

  fs::path dir_;
};

/// An array whose bytes are a simple function of their position.
Array make_array(DType dtype, std::vector<int64_t> shape) {
  Array a;
  a.dtype = dtype;
  a.shape = std::move(shape);
  a.bytes.resize(static_cast<size_t>(a.elements()) * dtype_size(dtype));
  for (size_t i = 0; i < a.bytes.size(); ++i) a.bytes[i] = static_cast<uint8_t>(i * 7 + 3);
  return a;
}

using pmp::testing::read_all;

void write_all(const fs::path& p, const std::string& bytes) {
  std::ofstream out(p, std::ios::binary | std::ios::trunc);
  out.write(bytes.data(), static_cast<std::streamsize>(bytes.size()));
}

/// A hand-made .npy file with the given header dict and data bytes.
std::string npy_bytes(const std::string& dict, const std::string& data) {
  std::string header = dict;
  while ((10 + header.size() + 1) % 64 != 0) header += ' ';
  header += '\n';
  std::string s = "\x93NUMPY";
  s += '\x01';
  s += '\x00';
  s += static_cast<char>(header.size() & 0xff);
  s += static_cast<char>(header.size() >> 8);
  return s + header + data;
}

constexpr DType kAllTypes[] = {DType::kUInt8, DType::kUInt16,  DType::kInt16,   DType::kInt32,
                               DType::kInt64, DType::kFloat16, DType::kFloat32, DType::kFloat64};

TEST_F(NpyTest, RoundTripsEveryDType) {
  for (DType dtype : kAllTypes) {
    SCOPED_TRACE(std::string(dtype_name(dtype)));
    const Array a = make_array(dtype, {2, 3, 4, 3});
    const fs::path p = dir_ / "a.npy";
    ASSERT_TRUE(write_npy(p, a).ok());
    auto b = read_npy(p);
    ASSERT_TRUE(b.ok()) << b.status().message;
    EXPECT_EQ(b->dtype, a.dtype);
    EXPECT_EQ(b->shape, a.shape);
    EXPECT_EQ(b->bytes, a.bytes);
  }
}

TEST_F(NpyTest, HeaderIsVersion1AlignedTo64) {
  const fs::path p = dir_ / "h.npy";
  ASSERT_TRUE(write_npy(p, make_array(DType::kFloat32, {5, 4, 6, 3})).ok());
  const std::string s = read_all(p);
  ASSERT_GE(s.size(), 10u);
  EXPECT_EQ(s.substr(0, 6), "\x93NUMPY");
  EXPECT_EQ(s[6], '\x01');
  EXPECT_EQ(s[7], '\x00');
  const size_t header_len = uint8_t(s[8]) | (size_t(uint8_t(s[9])) << 8);
  EXPECT_EQ((10 + header_len) % 64, 0u);
  const std::string header = s.substr(10, header_len);
  EXPECT_EQ(header.rfind("{'descr': '<f4', 'fortran_order': False, 'shape': (5, 4, 6, 3), }", 0),
            0u)
      << header;
  EXPECT_EQ(header.back(), '\n');
  EXPECT_EQ(s.size(), 10 + header_len + 5 * 4 * 6 * 3 * 4);
}

TEST_F(NpyTest, ShapesOfEveryRank) {
  struct Case {
    std::vector<int64_t> shape;
    const char* literal;
  };
  for (const Case& c : {Case{{7}, "(7,)"}, Case{{}, "()"}, Case{{0, 3}, "(0, 3)"},
                        Case{{2, 1, 1, 1, 1, 1, 1, 2, 3}, "(2, 1, 1, 1, 1, 1, 1, 2, 3)"}}) {
    SCOPED_TRACE(c.literal);
    const fs::path p = dir_ / "s.npy";
    const Array a = make_array(DType::kUInt8, c.shape);
    ASSERT_TRUE(write_npy(p, a).ok());
    EXPECT_NE(read_all(p).find(std::string("'shape': ") + c.literal + ", }"), std::string::npos);
    auto b = read_npy(p);
    ASSERT_TRUE(b.ok()) << b.status().message;
    EXPECT_EQ(b->shape, a.shape);
    EXPECT_EQ(b->bytes, a.bytes);
  }
}

TEST_F(NpyTest, WriteReplacesAtomicallyAndLeavesNoTemporaries) {
  const fs::path p = dir_ / "r.npy";
  ASSERT_TRUE(write_npy(p, make_array(DType::kInt64, {100})).ok());
  ASSERT_TRUE(write_npy(p, make_array(DType::kInt16, {3})).ok());
  auto b = read_npy(p);
  ASSERT_TRUE(b.ok());
  EXPECT_EQ(b->dtype, DType::kInt16);
  int files = 0;
  for (const auto& entry : fs::directory_iterator(dir_)) {
    ++files;
    EXPECT_EQ(entry.path().filename(), "r.npy");
  }
  EXPECT_EQ(files, 1);
}

TEST_F(NpyTest, WriteRejectsInconsistentArraysAndMissingDirectories) {
  Array a = make_array(DType::kFloat32, {2, 2});
  a.bytes.pop_back();
  EXPECT_EQ(write_npy(dir_ / "bad.npy", a).code, StatusCode::kInvalidArgument);
  EXPECT_FALSE(fs::exists(dir_ / "bad.npy"));
  EXPECT_FALSE(write_npy(dir_ / "no" / "such" / "dir.npy", make_array(DType::kUInt8, {1})).ok());
}

TEST_F(NpyTest, WritesRelativePaths) {
  const fs::path old = fs::current_path();
  fs::current_path(dir_);
  const Status s = write_npy("rel.npy", make_array(DType::kUInt8, {4}));
  fs::current_path(old);
  EXPECT_TRUE(s.ok()) << s.message;
  EXPECT_TRUE(read_npy(dir_ / "rel.npy").ok());
}

TEST_F(NpyTest, ReadRejectsMalformedFiles) {
  const std::string f4x2 = std::string(8, '\0');
  const std::string good =
      npy_bytes("{'descr': '<f4', 'fortran_order': False, 'shape': (2,), }", f4x2);
  struct Case {
    const char* name;
    std::string bytes;
    StatusCode code;
  };
  const Case cases[] = {
      {"empty", "", StatusCode::kCorrupt},
      {"bad magic", "\x93NUMPZ" + good.substr(6), StatusCode::kCorrupt},
      {"truncated data",
       npy_bytes("{'descr': '<f4', 'fortran_order': False, 'shape': (3,), }", f4x2),
       StatusCode::kCorrupt},
      {"trailing data",
       npy_bytes("{'descr': '<f4', 'fortran_order': False, 'shape': (1,), }", f4x2),
       StatusCode::kCorrupt},
      {"big-endian", npy_bytes("{'descr': '>f4', 'fortran_order': False, 'shape': (2,), }", f4x2),
       StatusCode::kUnsupported},
      {"bool", npy_bytes("{'descr': '|b1', 'fortran_order': False, 'shape': (8,), }", f4x2),
       StatusCode::kUnsupported},
      {"fortran", npy_bytes("{'descr': '|u1', 'fortran_order': True, 'shape': (2, 4), }", f4x2),
       StatusCode::kUnsupported},
      {"unknown key",
       npy_bytes("{'descr': '<f4', 'fortran_order': False, 'shape': (2,), 'x': 1, }", f4x2),
       StatusCode::kCorrupt},
      {"missing key", npy_bytes("{'descr': '<f4', 'shape': (2,), }", f4x2), StatusCode::kCorrupt},
      {"not a tuple", npy_bytes("{'descr': '<f4', 'fortran_order': False, 'shape': (2), }", f4x2),
       StatusCode::kCorrupt},
      {"negative", npy_bytes("{'descr': '<f4', 'fortran_order': False, 'shape': (-2,), }", f4x2),
       StatusCode::kCorrupt},
      {"overflow",
       npy_bytes("{'descr': '<f8', 'fortran_order': False, "
                 "'shape': (4294967296, 4294967296, 4294967296), }",
                 f4x2),
       StatusCode::kCorrupt},
      {"header past end", std::string("\x93NUMPY\x01\x00\xff\x7f{", 11), StatusCode::kCorrupt},
      {"version 9", std::string("\x93NUMPY\x09\x00\x00\x00", 10), StatusCode::kUnsupported},
  };
  for (const Case& c : cases) {
    SCOPED_TRACE(c.name);
    const fs::path p = dir_ / "m.npy";
    write_all(p, c.bytes);
    auto r = read_npy(p);
    ASSERT_FALSE(r.ok());
    EXPECT_EQ(r.status().code, c.code) << r.status().message;
    EXPECT_NE(r.status().message.find(p.string()), std::string::npos) << r.status().message;
  }
  EXPECT_EQ(read_npy(dir_ / "missing.npy").status().code, StatusCode::kNotFound);
}

TEST_F(NpyTest, FortranOrderOfOneLongAxisIsCOrder) {
  const fs::path p = dir_ / "f.npy";
  write_all(p, npy_bytes("{'descr': '|u1', 'fortran_order': True, 'shape': (1, 3), }", "abc"));
  auto r = read_npy(p);
  ASSERT_TRUE(r.ok()) << r.status().message;
  EXPECT_EQ(r->shape, (std::vector<int64_t>{1, 3}));
}

TEST_F(NpyTest, EveryTruncationAndByteFlipFailsCleanly) {
  const fs::path good = dir_ / "good.npy";
  ASSERT_TRUE(write_npy(good, make_array(DType::kUInt16, {3, 5})).ok());
  const std::string bytes = read_all(good);
  const fs::path p = dir_ / "mutated.npy";
  for (size_t n = 0; n < bytes.size(); ++n) {
    write_all(p, bytes.substr(0, n));
    EXPECT_FALSE(read_npy(p).ok()) << "truncated to " << n;
  }
  for (size_t i = 0; i < 128; ++i) {  // the header: every value of each byte position
    for (int v : {0x00, 0x20, 0x27, 0x29, 0x2c, 0x39, 0x7d, 0xff}) {
      std::string m = bytes;
      m[i] = static_cast<char>(v);
      write_all(p, m);
      (void)read_npy(p);  // may succeed (a space for a space); must not crash
    }
  }
}

// --- From memory ---------------------------------------------------------------------------------

/// npy_bytes as the bytes parse_npy views.
std::vector<uint8_t> npy_vec(const std::string& dict, const std::vector<uint8_t>& data) {
  const std::string s = npy_bytes(dict, std::string(data.begin(), data.end()));
  return {s.begin(), s.end()};
}

TEST(NpyMemoryTest, FortranOrderBigEndianAndConversions) {
  // int16 (2, 3) in Fortran order: memory holds column by column.
  std::vector<uint8_t> data;
  for (int16_t v : {0, 3, 1, 4, 2, 5}) data.push_back(uint8_t(v)), data.push_back(0);
  // Views point into their buffer: keep each buffer alive while its view is used.
  const auto b1 = npy_vec("{'descr': '<i2', 'fortran_order': True, 'shape': (2, 3), }", data);
  auto v = parse_npy(b1, "t");
  ASSERT_TRUE(v.ok()) << v.status().message;
  std::vector<int64_t> c(6);
  ASSERT_TRUE(npy_convert(*v, DType::kInt64, c.data(), 48, "t").ok());
  EXPECT_EQ(c, (std::vector<int64_t>{0, 1, 2, 3, 4, 5}));

  // Rank 3 Fortran: element (i, j, k) at i + 2 (j + 3 k).
  std::vector<uint8_t> f3;
  for (int k = 0; k < 4; ++k)
    for (int j = 0; j < 3; ++j)
      for (int i = 0; i < 2; ++i) f3.push_back(uint8_t(100 * i + 10 * j + k));
  std::vector<uint8_t> f3_fortran(24);
  for (int i = 0; i < 2; ++i)
    for (int j = 0; j < 3; ++j)
      for (int k = 0; k < 4; ++k) f3_fortran[i + 2 * (j + 3 * k)] = uint8_t(100 * i + 10 * j + k);
  const auto b2 =
      npy_vec("{'descr': '|u1', 'fortran_order': True, 'shape': (2, 3, 4), }", f3_fortran);
  v = parse_npy(b2, "t");
  ASSERT_TRUE(v.ok());
  std::vector<uint8_t> c3(24);
  ASSERT_TRUE(npy_convert(*v, DType::kUInt8, c3.data(), 24, "t").ok());
  for (int i = 0; i < 2; ++i)
    for (int j = 0; j < 3; ++j)
      for (int k = 0; k < 4; ++k) EXPECT_EQ(c3[(i * 3 + j) * 4 + k], 100 * i + 10 * j + k);

  // Big-endian float64 to float32, rounding to nearest.
  const double d = 0.1;
  uint64_t raw;
  std::memcpy(&raw, &d, 8);
  std::vector<uint8_t> be;
  for (int s = 56; s >= 0; s -= 8) be.push_back(uint8_t(raw >> s));
  const auto b3 = npy_vec("{'descr': '>f8', 'fortran_order': False, 'shape': (1,), }", be);
  v = parse_npy(b3, "t");
  ASSERT_TRUE(v.ok());
  float f = 0;
  ASSERT_TRUE(npy_convert(*v, DType::kFloat32, &f, 4, "t").ok());
  EXPECT_EQ(f, 0.1f);
  // Floats never become integers; integers that do not fit are refused.
  EXPECT_FALSE(npy_convert(*v, DType::kInt64, c.data(), 8, "t").ok());
  const auto b4 = npy_vec("{'descr': '<i2', 'fortran_order': False, 'shape': (1,), }", {0, 1});
  v = parse_npy(b4, "t");
  ASSERT_TRUE(v.ok());
  uint8_t small = 0;
  EXPECT_FALSE(npy_convert(*v, DType::kUInt8, &small, 1, "t").ok());
}

TEST(NpyMemoryTest, RejectsBadHeaders) {
  const std::vector<uint8_t> four(4);
  for (const char* header : {
           "{'descr': '<f4', 'fortran_order': False}",                            // no shape
           "{'descr': '<f4', 'fortran_order': Maybe, 'shape': (1,), }",           // bad bool
           "{'descr': '<c8', 'fortran_order': False, 'shape': (1,), }",           // complex
           "{'descr': [('a', '<f4')], 'fortran_order': False, 'shape': (1,), }",  // structured
           "{'descr': '<f4', 'fortran_order': False, 'shape': (2,), }",           // too little data
           "{'descr': '<f4', 'fortran_order': False, 'shape': (1), }",            // not a tuple
           "{'descr': '<f4', 'fortran_order': False, 'shape': (99999999999, 99999999999, "
           "99999999999), }",  // overflow
           "['descr']",
       })
    EXPECT_FALSE(parse_npy(npy_vec(header, four), "t").ok()) << header;
  EXPECT_TRUE(
      parse_npy(npy_vec("{'descr': '<f4', 'fortran_order': False, 'shape': (1,), }", four), "t")
          .ok());
  const std::vector<uint8_t> junk = {0x93, 'N', 'U', 'M', 'P', 'Y', 1, 0, 0xff, 0xff};
  EXPECT_FALSE(parse_npy(junk, "t").ok());
  // Messages name the origin, then what is wrong.
  auto bad = parse_npy(npy_vec("{'descr': '<c8', 'fortran_order': False, 'shape': (1,), }", four),
                       "m.npz: key 'x'");
  ASSERT_FALSE(bad.ok());
  EXPECT_EQ(bad.status().message.rfind("m.npz: key 'x': npy: dtype '<c8'", 0), 0u)
      << bad.status().message;
}

// --- NumPy itself -----------------------------------------------------------------------------

/// Runs a shell command and returns its stdout, or nullopt if it failed.
std::optional<std::string> run(const std::string& command) {
  FILE* pipe = ::popen(command.c_str(), "r");
  if (!pipe) return std::nullopt;
  std::string out;
  char buf[4096];
  while (size_t n = std::fread(buf, 1, sizeof buf, pipe)) out.append(buf, n);
  const int rc = ::pclose(pipe);
  if (rc != 0) return std::nullopt;
  return out;
}

/// A Python interpreter that can import numpy (the first python3 on PATH may be a virtual
/// environment without it, while Debian's python3-numpy belongs to /usr/bin/python3).
std::optional<std::string> python_with_numpy() {
  for (const char* candidate : {"python3", "/usr/bin/python3"}) {
    if (run(std::string(candidate) + " -c 'import numpy' 2>/dev/null")) return candidate;
  }
  return std::nullopt;
}

std::string trim(std::string s) {
  while (!s.empty() && (s.back() == '\n' || s.back() == ' ')) s.pop_back();
  return s;
}

TEST_F(NpyTest, NumpyLoadsWhatPmpWrites) {
  const auto python = python_with_numpy();
  if (!python) GTEST_SKIP() << "python3 with numpy not found (Debian: apt install python3-numpy)";
  struct Case {
    Array array;
    const char* expected;  // dtype, shape and sum as NumPy prints them
  };
  Array f32;
  f32.dtype = DType::kFloat32;
  f32.shape = {2, 3, 4, 3};
  for (int i = 0; i < 72; ++i) {
    const float v = 0.5f * float(i);
    f32.bytes.resize(f32.bytes.size() + 4);
    std::memcpy(f32.bytes.data() + 4 * i, &v, 4);
  }
  Array u8 = make_array(DType::kUInt8, {5});
  Array f16;
  f16.dtype = DType::kFloat16;
  f16.shape = {3};
  for (float v : {1.5f, -2.0f, 0.25f}) {
    const uint16_t h = float_to_half(v);
    f16.bytes.push_back(static_cast<uint8_t>(h & 0xff));
    f16.bytes.push_back(static_cast<uint8_t>(h >> 8));
  }
  Array i64;
  i64.dtype = DType::kInt64;
  i64.shape = {2, 2};
  for (int64_t v : {int64_t(1) << 40, int64_t(-3), int64_t(7), int64_t(0)}) {
    i64.bytes.resize(i64.bytes.size() + 8);
    std::memcpy(i64.bytes.data() + i64.bytes.size() - 8, &v, 8);
  }
  // u8 bytes are (i * 7 + 3) % 256 for i < 5: 3 10 17 24 31.
  const Case cases[] = {{f32, "float32 (2, 3, 4, 3) 1278.0"},
                        {u8, "uint8 (5,) 85.0"},
                        {f16, "float16 (3,) -0.25"},
                        {i64, "int64 (2, 2) 1099511627780.0"}};
  for (const Case& c : cases) {
    SCOPED_TRACE(c.expected);
    const fs::path p = dir_ / "for_numpy.npy";
    ASSERT_TRUE(write_npy(p, c.array).ok());
    const auto out = run(*python + " -c \"import numpy as np; a=np.load('" + p.string() +
                         "'); print(a.dtype, a.shape, float(a.sum(dtype=np.float64)))\"");
    ASSERT_TRUE(out.has_value());
    EXPECT_EQ(trim(*out), c.expected);
  }
}

TEST_F(NpyTest, PmpReadsWhatNumpyWrites) {
  const auto python = python_with_numpy();
  if (!python) GTEST_SKIP() << "python3 with numpy not found (Debian: apt install python3-numpy)";
  struct Case {
    const char* expr;
    DType dtype;
    std::vector<int64_t> shape;
  };
  const Case cases[] = {
      {"np.arange(24, dtype='<f4').reshape(2, 3, 4) * 0.5", DType::kFloat32, {2, 3, 4}},
      {"np.arange(10, dtype=np.uint8)", DType::kUInt8, {10}},
      {"np.arange(6, dtype='<u2').reshape(3, 2) * 1000", DType::kUInt16, {3, 2}},
      {"np.arange(6, dtype='<i2') - 3", DType::kInt16, {6}},
      {"np.arange(4, dtype='<i4') * -100000", DType::kInt32, {4}},
      {"np.arange(3, dtype='<i8') << 40", DType::kInt64, {3}},
      {"np.array([1.5, -2, 65504], dtype='<f2')", DType::kFloat16, {3}},
      {"np.linspace(0, 1, 5)", DType::kFloat64, {5}},
      {"np.float32(3.25)", DType::kFloat32, {}},
      {"np.zeros((0, 3), dtype='<f4')", DType::kFloat32, {0, 3}},
      {"np.asfortranarray(np.arange(6, dtype=np.uint8).reshape(1, 6))", DType::kUInt8, {1, 6}},
  };
  for (const Case& c : cases) {
    SCOPED_TRACE(c.expr);
    const fs::path p = dir_ / "from_numpy.npy";
    const fs::path raw = dir_ / "from_numpy.raw";
    // NumPy writes the .npy and, beside it, the C-order bytes to compare against.
    ASSERT_TRUE(run(*python + " -c \"import numpy as np; a=np.asarray(" + c.expr + "); np.save('" +
                    p.string() + "', a); open('" + raw.string() +
                    "', 'wb').write(np.ascontiguousarray(a).tobytes())\""));
    auto a = read_npy(p);
    ASSERT_TRUE(a.ok()) << a.status().message;
    EXPECT_EQ(a->dtype, c.dtype);
    EXPECT_EQ(a->shape, c.shape);
    const std::string expected = read_all(raw);
    EXPECT_EQ(std::string(a->bytes.begin(), a->bytes.end()), expected);
  }
}

}  // namespace
}  // namespace pmp::formats
