// The base library: status and errors, portable randomness, text, files, JSON fields, geometry.
#include <gtest/gtest.h>

#include <filesystem>
#include <new>
#include <numeric>
#include <system_error>

#include "pmp/core/error.hpp"
#include "pmp/core/file.hpp"
#include "pmp/core/geometry.hpp"
#include "pmp/core/json_reader.hpp"
#include "pmp/core/random.hpp"
#include "pmp/core/status.hpp"
#include "pmp/core/text.hpp"
#include "pmp/core/time.hpp"

namespace pmp {
namespace {

namespace fs = std::filesystem;

TEST(StatusTest, OkIsThePredicateAndOkStatusTheFactory) {
  EXPECT_TRUE(OkStatus().ok());
  const Status bad = make_error(StatusCode::kCorrupt, "chunk 3: crc mismatch");
  EXPECT_FALSE(bad.ok());
  EXPECT_EQ(bad.code, StatusCode::kCorrupt);
  EXPECT_STREQ(status_code_name(StatusCode::kOutOfMemory), "out of memory");
}

TEST(StatusTest, ResultHoldsAValueOrItsError) {
  Result<int> good = 7;
  ASSERT_TRUE(good.ok());
  EXPECT_EQ(*good, 7);
  EXPECT_TRUE(good.status().ok());
  Result<int> bad = make_error(StatusCode::kNotFound, "no episode 'x'");
  EXPECT_FALSE(bad.ok());
  EXPECT_EQ(bad.status().message, "no episode 'x'");
  EXPECT_EQ(bad.value_or(-1), -1);
  // A Result made from an OK Status is a bug in the caller, reported as one.
  Result<int> odd = OkStatus();
  EXPECT_FALSE(odd.ok());
  EXPECT_EQ(odd.status().code, StatusCode::kInternal);
}

TEST(StatusDeathTest, ValueOfAFailedResultAbortsWithItsMessage) {
  Result<int> bad = make_error(StatusCode::kCorrupt, "block 9 is torn");
  EXPECT_DEATH((void)bad.value(), "value\\(\\) of a failed Result: corrupt: block 9 is torn");
}

Status returns_early(bool fail, int& reached) {
  PMP_RETURN_IF_ERROR(fail ? make_error(StatusCode::kIoError, "disk") : OkStatus());
  reached = 1;
  return OkStatus();
}

TEST(StatusTest, ReturnIfErrorReturnsTheFailure) {
  int reached = 0;
  EXPECT_EQ(returns_early(true, reached).code, StatusCode::kIoError);
  EXPECT_EQ(reached, 0);
  EXPECT_TRUE(returns_early(false, reached).ok());
  EXPECT_EQ(reached, 1);
}

TEST(ErrorTest, CheckThrowsInvalidArgumentWithTheStreamedMessage) {
  try {
    const int batch = 0;
    PMP_CHECK(batch > 0, "batch_size must be >= 1, got ", batch);
    FAIL() << "no throw";
  } catch (const Error& e) {
    EXPECT_EQ(e.code(), StatusCode::kInvalidArgument);
    EXPECT_STREQ(e.what(), "batch_size must be >= 1, got 0");
    EXPECT_EQ(e.status().code, StatusCode::kInvalidArgument);
  }
  try {
    PMP_INTERNAL_ASSERT(1 + 1 == 3, "arithmetic");
    FAIL() << "no throw";
  } catch (const Error& e) {
    EXPECT_EQ(e.code(), StatusCode::kInternal);
    EXPECT_NE(std::string(e.what()).find("(1 + 1 == 3) arithmetic"), std::string::npos);
    EXPECT_NE(std::string(e.what()).find("core_test.cpp:"), std::string::npos);
  }
}

TEST(ErrorTest, ValueOrThrowTurnsAStatusIntoAnError) {
  EXPECT_EQ(value_or_throw(Result<int>(3)), 3);
  try {
    value_or_throw(Result<int>(make_error(StatusCode::kBusy, "locked")));
    FAIL() << "no throw";
  } catch (const Error& e) {
    EXPECT_EQ(e.code(), StatusCode::kBusy);
    EXPECT_STREQ(e.what(), "locked");
  }
}

TEST(ErrorTest, CurrentExceptionsMapToCodes) {
  auto code_of = [](auto thrower) {
    try {
      thrower();
    } catch (...) {
      return status_of_current_exception();
    }
    return OkStatus();
  };
  EXPECT_EQ(code_of([] { throw std::bad_alloc(); }).code, StatusCode::kOutOfMemory);
  EXPECT_EQ(code_of([] { throw std::invalid_argument("x"); }).code, StatusCode::kInvalidArgument);
  EXPECT_EQ(code_of([] { throw std::runtime_error("y"); }).code, StatusCode::kFailed);
  EXPECT_EQ(
      code_of([] { throw std::system_error(std::make_error_code(std::errc::io_error)); }).code,
      StatusCode::kIoError);
  EXPECT_EQ(code_of([] { throw std::out_of_range("z"); }).code, StatusCode::kInternal);
  EXPECT_EQ(code_of([] { throw 7; }).code, StatusCode::kInternal);
  const Status s = code_of([] { throw Error(StatusCode::kCorrupt, "torn"); });
  EXPECT_EQ(s.code, StatusCode::kCorrupt);
  EXPECT_EQ(s.message, "torn");
}

TEST(RandomTest, DrawsAreTheSameOnEveryStandardLibrary) {
  // Fixed values: splitmix64 and our mappings are pure integer and IEEE arithmetic.
  EXPECT_EQ(splitmix64(0), 0xE220A8397B1DCDAFull);
  EXPECT_EQ(hash_text(""), 0xCBF29CE484222325ull);
  EXPECT_EQ(hash_text("a"), 0xAF63DC4C8601EC8Cull);
  Rng a(42), b(42);
  for (int i = 0; i < 100; ++i) ASSERT_EQ(a.next(), b.next());
  Rng first(0);
  EXPECT_EQ(first.next(), splitmix64(0));
}

TEST(RandomTest, UniformBelowAndNormalHaveTheirDistributions) {
  Rng rng(7);
  const int n = 200000;
  double sum = 0, sum2 = 0, usum = 0;
  std::vector<int> counts(5, 0);
  for (int i = 0; i < n; ++i) {
    const double x = rng.normal(1.0, 2.0);
    sum += x;
    sum2 += x * x;
    const double u = rng.uniform(-1.0, 3.0);
    ASSERT_GE(u, -1.0);
    ASSERT_LT(u, 3.0);
    usum += u;
    const uint64_t k = rng.below(5);
    ASSERT_LT(k, 5u);
    ++counts[size_t(k)];
  }
  const double mean = sum / n, var = sum2 / n - mean * mean;
  EXPECT_NEAR(mean, 1.0, 0.02);
  EXPECT_NEAR(var, 4.0, 0.06);
  EXPECT_NEAR(usum / n, 1.0, 0.01);
  for (int c : counts) EXPECT_NEAR(c, n / 5, n / 100);
}

TEST(TextTest, ShapesBytesAndNumbers) {
  const std::vector<int64_t> s23 = {2, 3}, s5 = {5}, s0 = {};
  EXPECT_EQ(shape_text(s23), "[2,3]");
  EXPECT_EQ(shape_text(s0), "[]");
  EXPECT_EQ(shape_text(s23, ShapeStyle::kPython), "(2, 3)");
  EXPECT_EQ(shape_text(s5, ShapeStyle::kPython), "(5,)");
  EXPECT_EQ(shape_text(s0, ShapeStyle::kPython), "()");
  EXPECT_EQ(human_bytes(512), "512 B");
  EXPECT_EQ(human_bytes(1536), "1.5 KiB");
  EXPECT_EQ(human_bytes(3ull << 30), "3.0 GiB");
  EXPECT_EQ(number_text(-0.0, 4), "0");
  EXPECT_EQ(number_text(3.14159, 3), "3.14");
  EXPECT_EQ(number_text(std::nan(""), 3), "nan");
}

TEST(FileTest, AtomicWriteThenReadRoundTrips) {
  const fs::path dir = fs::temp_directory_path() / ("pmp_core_test_" + random_hex(8));
  fs::create_directories(dir);
  const fs::path file = dir / "a.json";
  ASSERT_TRUE(write_file_atomic(file, "{\"x\": 1}").ok());
  ASSERT_TRUE(write_file_atomic(file, "{\"x\": 2}").ok());  // replaces
  auto back = read_file(file);
  ASSERT_TRUE(back.ok()) << back.status().message;
  EXPECT_EQ(*back, "{\"x\": 2}");
  EXPECT_EQ(read_file_or_throw(file), "{\"x\": 2}");
  // No temporary file is left beside it.
  int entries = 0;
  for ([[maybe_unused]] const auto& e : fs::directory_iterator(dir)) ++entries;
  EXPECT_EQ(entries, 1);
  auto missing = read_file(dir / "nope");
  ASSERT_FALSE(missing.ok());
  EXPECT_EQ(missing.status().code, StatusCode::kNotFound);
  EXPECT_NE(missing.status().message.find("nope"), std::string::npos);
  const Status s = write_file_atomic(dir / "no_such_dir" / "b", "x");
  EXPECT_FALSE(s.ok());
  EXPECT_THROW(write_file_atomic_or_throw(dir / "no_such_dir" / "b", "x"), Error);
  fs::remove_all(dir);
}

TEST(JsonFieldsTest, OneWordingForBadFields) {
  const nlohmann::json j = {{"batch_size", "x"}, {"lr", -1.0}, {"name", 3}, {"n", 70000}};
  auto message = [](auto f) {
    try {
      f();
    } catch (const fields::FieldError& e) {
      return std::string(e.what());
    }
    return std::string("no error");
  };
  EXPECT_EQ(message([&] { fields::get<int>(j, "batch_size", "loader", 1); }),
            "loader.batch_size: expected an integer >= 1, got \"x\"");
  EXPECT_EQ(message([&] { fields::get<std::string>(j, "name", "policy"); }),
            "policy.name: expected a string, got 3");
  EXPECT_EQ(message([&] { fields::get<int16_t>(j, "n", "cfg"); }),
            "cfg.n: expected an integer that fits 16 bits, got 70000");
  EXPECT_EQ(message([&] { fields::get<int>(j, "missing", "cfg"); }), "cfg.missing: missing");
  EXPECT_EQ(fields::get<int>(j, "n", "cfg"), 70000);
  int kept = 5;
  fields::read(j, "absent", "cfg", kept);
  EXPECT_EQ(kept, 5);
}

TEST(JsonFieldsTest, ObjectReaderRejectsUnknownKeysAndChecksRanges) {
  const nlohmann::json j = {{"lr", 0.0}, {"steps", 10}, {"stesp", 3}};
  fields::ObjectReader r(j, "optim");
  int steps = 0;
  r.read("steps", steps, 1);
  EXPECT_EQ(steps, 10);
  double lr = 1;
  try {
    r.number("lr", lr, 0, /*exclusive=*/true);
    FAIL() << "lr 0 accepted";
  } catch (const fields::FieldError& e) {
    EXPECT_STREQ(e.what(), "optim.lr: expected a number > 0, got 0.0");
  }
  try {
    r.finish();
    FAIL() << "unknown key accepted";
  } catch (const fields::FieldError& e) {
    EXPECT_STREQ(e.what(), "optim.stesp: unknown key (known here: steps, lr)");
  }
  EXPECT_THROW(fields::ObjectReader(nlohmann::json::array(), "x"), fields::FieldError);
}

TEST(GeometryTest, PosesComposeAndInvert) {
  // A rotation of 90 degrees about z and a translation (1, 2, 3).
  const Pose p = {0, -1, 0, 1, 1, 0, 0, 2, 0, 0, 1, 3, 0, 0, 0, 1};
  const Pose inv = inverse_rigid(p);
  const Pose id = multiply(p, inv);
  for (int i = 0; i < 16; ++i) EXPECT_NEAR(id[size_t(i)], identity_pose()[size_t(i)], 1e-12) << i;
  // p maps the origin to its translation, inv maps it back.
  const Pose q = multiply(inv, {1, 0, 0, 1, 0, 1, 0, 2, 0, 0, 1, 3, 0, 0, 0, 1});
  EXPECT_NEAR(q[3], 0, 1e-12);
  EXPECT_NEAR(q[7], 0, 1e-12);
  EXPECT_NEAR(q[11], 0, 1e-12);
  const Box3 box{{0, 0, 0}, {1, 2, 3}};
  EXPECT_TRUE(box.contains(1, 2, 3));
  EXPECT_FALSE(box.contains(1.01, 0, 0));
}

TEST(TimeTest, StopwatchAdvancesAndTimestampsAreIso8601) {
  const Stopwatch w;
  EXPECT_GE(w.seconds(), 0.0);
  const std::string now = utc_now();
  ASSERT_EQ(now.size(), 20u);
  EXPECT_EQ(now[4], '-');
  EXPECT_EQ(now[10], 'T');
  EXPECT_EQ(now.back(), 'Z');
}

}  // namespace
}  // namespace pmp
