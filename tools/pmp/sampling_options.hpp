// The sampler options `pmp eval` and `pmp serve` share (evaluate::RunnerOptions): several
// chunks sampled per request and reduced to one, and the initial-noise temperature
// (evaluate/README.md; measured in evaluate/LEARNING.md section 7).
#pragma once

#include <CLI/CLI.hpp>
#include <map>
#include <string>

#include "pmp/evaluate/inference.hpp"
#include "pmp/evaluate/results.hpp"

namespace pmp::cli {

/// --samples, --sample-reduce, --medoid-neighbours and --temperature, into `o`.
inline void add_sampling_options(CLI::App* sub, evaluate::RunnerOptions& o) {
  using Reduce = evaluate::RunnerOptions::SampleReduce;
  sub->add_option("--samples", o.samples,
                  "Chunks sampled per request from the same observation, reduced to one by "
                  "--sample-reduce (less DDIM sampling variance)")
      ->capture_default_str()
      ->check(CLI::Range(1, 256));
  sub->add_option("--sample-reduce", o.sample_reduce,
                  "How --samples chunks become one: medoid (the sample closest to the others, "
                  "a real trajectory; default) or mean")
      ->transform(CLI::CheckedTransformer(
          std::map<std::string, Reduce>{{"medoid", Reduce::kMedoid}, {"mean", Reduce::kMean}}))
      ->option_text("medoid|mean");
  sub->add_option("--medoid-neighbours", o.medoid_neighbours,
                  "--sample-reduce medoid: average the medoid with its nearest samples, K in all "
                  "(1: the medoid alone)")
      ->capture_default_str()
      ->check(CLI::Range(1, 256));
  sub->add_option("--temperature", o.temperature,
                  "Initial-noise scale of the DDIM sampler (1: EDM's sigma_max; below 1 samples "
                  "spread less)")
      ->capture_default_str()
      ->check(CLI::Range(0.0, 10.0));
}

/// The sampler options into the results' settings (to_json records those that differ from one
/// plain sample).
inline void record_sampling(const evaluate::RunnerOptions& o, evaluate::EvalSettings& settings) {
  const bool medoid = o.sample_reduce == evaluate::RunnerOptions::SampleReduce::kMedoid;
  settings.temperature = o.temperature;
  settings.samples = o.samples;
  settings.sample_reduce = medoid ? "medoid" : "mean";
  settings.medoid_neighbours = o.medoid_neighbours;
}

}  // namespace pmp::cli
