// `pmp report`: Markdown + HTML comparing policy variants, with plots drawn by pmp::plot.
#include "pmp/evaluate/report.hpp"

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <ctime>
#include <fstream>
#include <optional>
#include <set>
#include <sstream>
#include <stdexcept>

#include "pmp/core/file.hpp"
#include "pmp/core/time.hpp"
#include "pmp/plot/plot.hpp"

namespace pmp::evaluate {

namespace fs = std::filesystem;
using nlohmann::json;

namespace {

constexpr double kNaN = std::numeric_limits<double>::quiet_NaN();

double number_or_nan(const json& j, const char* key, const std::string& where) {
  if (!j.contains(key) || j.at(key).is_null()) return kNaN;
  if (!j.at(key).is_number())
    throw std::runtime_error(where + ": field '" + key + "' is not a number");
  return j.at(key).get<double>();
}

std::string percent(double rate) {
  char buf[32];
  std::snprintf(buf, sizeof buf, "%.1f", rate * 100);
  return buf;
}

std::string fixed(double v, int decimals) {
  if (!std::isfinite(v)) return "–";
  char buf[48];
  std::snprintf(buf, sizeof buf, "%.*f", decimals, v);
  return buf;
}

std::string general(double v) {
  if (!std::isfinite(v)) return "–";
  char buf[48];
  std::snprintf(buf, sizeof buf, "%.4g", v);
  return buf;
}

/// A success cell: "85.0 [64.0, 94.8]" (percent, 95 % Wilson interval).
std::string success_cell(const SuccessStats& s) {
  if (s.episodes == 0) return "–";
  return percent(s.rate) + " [" + percent(s.ci.lo) + ", " + percent(s.ci.hi) + "]";
}

/// A table both writers render: the first row is the header.
struct Table {
  std::vector<std::vector<std::string>> rows;
  std::vector<bool> bold;  ///< per row (summary rows)
  void add(std::vector<std::string> row, bool strong = false) {
    rows.push_back(std::move(row));
    bold.push_back(strong);
  }
};

std::string escape_html(const std::string& s) {
  std::string out;
  for (char c : s) {
    switch (c) {
      case '&':
        out += "&amp;";
        break;
      case '<':
        out += "&lt;";
        break;
      case '>':
        out += "&gt;";
        break;
      case '"':
        out += "&quot;";
        break;
      default:
        out += c;
    }
  }
  return out;
}

std::string escape_md(const std::string& s) {
  std::string out;
  for (char c : s) {
    if (c == '|')
      out += "\\|";
    else if (c == '\n')
      out += ' ';
    else
      out += c;
  }
  return out;
}

/// The report as a list of blocks, rendered twice (Markdown, HTML).
struct Block {
  enum Kind { kHeading, kParagraph, kTable, kImage, kList } kind;
  std::string text;  // heading / paragraph / image caption
  std::string path;  // image path relative to the report
  Table table;
  std::vector<std::string> items;
};

std::string to_markdown(const std::string& title, const std::vector<Block>& blocks) {
  std::ostringstream md;
  md << "# " << title << "\n\n";
  for (const Block& b : blocks) {
    switch (b.kind) {
      case Block::kHeading:
        md << "## " << b.text << "\n\n";
        break;
      case Block::kParagraph:
        md << b.text << "\n\n";
        break;
      case Block::kList:
        for (const auto& item : b.items) md << "- " << item << "\n";
        md << "\n";
        break;
      case Block::kImage:
        md << "![" << escape_md(b.text) << "](" << b.path << ")\n\n";
        break;
      case Block::kTable: {
        const auto& rows = b.table.rows;
        if (rows.empty()) break;
        for (size_t r = 0; r < rows.size(); ++r) {
          md << "|";
          for (const auto& cell : rows[r]) {
            const bool strong = b.table.bold[r] && !cell.empty() && cell != "–";
            md << " " << (strong ? "**" : "") << escape_md(cell) << (strong ? "**" : "") << " |";
          }
          md << "\n";
          if (r == 0) {
            md << "|";
            for (size_t c = 0; c < rows[0].size(); ++c)  // text columns left, numbers right
              md << (c == 0 || rows[0][c] == "Category" ? " :-- |" : " --: |");
            md << "\n";
          }
        }
        md << "\n";
        break;
      }
    }
  }
  return md.str();
}

std::string to_html(const std::string& title, const std::vector<Block>& blocks) {
  std::ostringstream h;
  h << "<!DOCTYPE html>\n<html><head><meta charset=\"utf-8\"><title>" << escape_html(title)
    << "</title>\n<style>body{font-family:sans-serif;max-width:1100px;margin:2em auto;color:#222}"
       "table{border-collapse:collapse;margin:1em 0}td,th{border:1px solid #ccc;padding:4px 8px;"
       "text-align:right}td:first-child,th:first-child{text-align:left}tr.sum{font-weight:bold;"
       "background:#f4f4f4}img{max-width:100%;border:1px solid #eee}figure{margin:1em 0}"
       "figcaption{color:#555;font-size:90%}</style></head><body>\n<h1>"
    << escape_html(title) << "</h1>\n";
  for (const Block& b : blocks) {
    switch (b.kind) {
      case Block::kHeading:
        h << "<h2>" << escape_html(b.text) << "</h2>\n";
        break;
      case Block::kParagraph:
        h << "<p>" << escape_html(b.text) << "</p>\n";
        break;
      case Block::kList:
        h << "<ul>\n";
        for (const auto& item : b.items) h << "<li>" << escape_html(item) << "</li>\n";
        h << "</ul>\n";
        break;
      case Block::kImage:
        h << "<figure><img src=\"" << escape_html(b.path) << "\" alt=\"" << escape_html(b.text)
          << "\"><figcaption>" << escape_html(b.text) << "</figcaption></figure>\n";
        break;
      case Block::kTable: {
        h << "<table>\n";
        for (size_t r = 0; r < b.table.rows.size(); ++r) {
          h << (b.table.bold[r] ? "<tr class=\"sum\">" : "<tr>");
          for (const auto& cell : b.table.rows[r])
            h << (r == 0 ? "<th>" : "<td>") << escape_html(cell) << (r == 0 ? "</th>" : "</td>");
          h << "</tr>\n";
        }
        h << "</table>\n";
        break;
      }
    }
  }
  h << "</body></html>\n";
  return h.str();
}

/// Moving average over `window` points (keeps NaN gaps out of the mean).
std::vector<double> smooth(const std::vector<double>& y, size_t window) {
  if (window <= 1) return y;
  std::vector<double> out(y.size(), kNaN);
  double sum = 0;
  size_t count = 0;
  for (size_t i = 0; i < y.size(); ++i) {
    if (std::isfinite(y[i])) sum += y[i], ++count;
    if (i >= window && std::isfinite(y[i - window])) sum -= y[i - window], --count;
    if (count) out[i] = sum / double(count);
  }
  return out;
}

bool all_positive(const std::vector<plot::Series>& series) {
  bool any = false;
  for (const auto& s : series)
    for (double v : s.y)
      if (std::isfinite(v)) {
        if (v <= 0) return false;
        any = true;
      }
  return any;
}

/// A line chart of one metric over steps for every variant that logged it; false if none did.
bool metric_chart(const std::vector<const ReportVariant*>& variants, double MetricsRow::*field,
                  const std::string& title, const std::string& y_label, bool smoothed,
                  const fs::path& png) {
  plot::LineChart chart{title, "step", y_label, false, {}};
  bool any = false;
  for (const auto* v : variants) {
    plot::Series s{v->label, {}, {}};
    for (const auto& row : v->metrics) {
      if (!std::isfinite(row.*field)) continue;
      s.x.push_back(double(row.step));
      s.y.push_back(row.*field);
    }
    any |= !s.x.empty();
    if (smoothed) s.y = smooth(s.y, std::max<size_t>(1, s.y.size() / 50));
    chart.series.push_back(std::move(s));  // kept even if empty: colours match the bars
  }
  if (!any) return false;
  chart.log_y = all_positive(chart.series);
  plot::write_line_chart(chart, png, 800, 450);
  return true;
}

/// Mean of the last `fraction` of a metric's logged values.
double tail_mean(const std::vector<MetricsRow>& rows, double MetricsRow::*field, double fraction) {
  std::vector<double> v;
  for (const auto& r : rows)
    if (std::isfinite(r.*field)) v.push_back(r.*field);
  if (v.empty()) return kNaN;
  const size_t n = std::max<size_t>(1, size_t(double(v.size()) * fraction));
  double sum = 0;
  for (size_t i = v.size() - n; i < v.size(); ++i) sum += v[i];
  return sum / double(n);
}

double last_of(const std::vector<MetricsRow>& rows, double MetricsRow::*field) {
  for (auto it = rows.rbegin(); it != rows.rend(); ++it)
    if (std::isfinite((*it).*field)) return (*it).*field;
  return kNaN;
}

double min_of(const std::vector<MetricsRow>& rows, double MetricsRow::*field) {
  double m = kNaN;
  for (const auto& r : rows)
    if (std::isfinite(r.*field) && !(m <= r.*field)) m = r.*field;
  return m;
}

/// A file name made of [A-Za-z0-9._-] from a label.
std::string slug(const std::string& s) {
  std::string out;
  for (char c : s)
    out +=
        (std::isalnum(static_cast<unsigned char>(c)) || c == '-' || c == '.' || c == '_') ? c : '_';
  return out.empty() ? "variant" : out;
}

}  // namespace

std::vector<MetricsRow> read_metrics(const fs::path& jsonl, std::string* warning) {
  std::ifstream in(jsonl, std::ios::binary);
  if (!in) throw std::runtime_error(jsonl.string() + ": cannot open training metrics");
  std::stringstream buffer;
  buffer << in.rdbuf();
  const std::string text = buffer.str();
  std::vector<MetricsRow> rows;
  size_t pos = 0;
  for (int line = 1; pos < text.size(); ++line) {
    const size_t end = text.find('\n', pos);
    const bool last_unterminated = end == std::string::npos;
    const std::string content = text.substr(pos, last_unterminated ? std::string::npos : end - pos);
    pos = last_unterminated ? text.size() : end + 1;
    if (content.find_first_not_of(" \t\r") == std::string::npos) continue;
    const std::string where = jsonl.string() + ": line " + std::to_string(line);
    try {
      const json j = json::parse(content);
      if (!j.is_object()) throw std::runtime_error(where + ": not a JSON object");
      if (!j.contains("step") || !j["step"].is_number())
        throw std::runtime_error(where + ": field 'step' is missing or not a number");
      MetricsRow row;
      row.step = j["step"].get<int64_t>();
      row.loss = number_or_nan(j, "loss", where);
      row.step_s = number_or_nan(j, "step_s", where);
      row.samples_per_s = number_or_nan(j, "samples_per_s", where);
      if (j.value("validated", true)) {
        row.val_loss = number_or_nan(j, "val_loss", where);
        row.val_action_mse = number_or_nan(j, "val_action_mse", where);
      }
      rows.push_back(row);
    } catch (const json::exception& e) {
      if (last_unterminated) {  // a run still writing its newest line
        if (warning) *warning = where + ": incomplete last line skipped";
        break;
      }
      throw std::runtime_error(where + ": not JSON: " + e.what());
    }
  }
  return rows;
}

ReportVariant load_variant(const fs::path& path, const std::string& label,
                           std::vector<std::string>* warnings) {
  std::error_code ec;
  if (!fs::is_directory(path, ec)) throw std::runtime_error(path.string() + ": not a directory");
  ReportVariant v;
  if (fs::exists(path / "metrics.jsonl")) {
    v.run_dir = path;
    std::string warning;
    v.metrics = read_metrics(path / "metrics.jsonl", &warning);
    if (!warning.empty() && warnings) warnings->push_back(warning);
  }
  for (const fs::path& dir : {path, path / "eval"}) {
    if (fs::exists(dir / "results.json")) {
      v.eval_dir = dir;
      v.results = read_results(dir / "results.json");
      break;
    }
  }
  if (v.run_dir.empty() && !v.results)
    throw std::runtime_error(path.string() +
                             ": neither a training run (metrics.jsonl) nor an evaluation "
                             "(results.json or eval/results.json)");
  v.label = label;
  if (v.label.empty() && v.results) v.label = v.results->variant;
  if (v.label.empty()) {
    fs::path p = fs::absolute(path).lexically_normal();
    if (p.filename().empty()) p = p.parent_path();
    if (p.filename() == "eval" && p.has_parent_path()) p = p.parent_path();
    v.label = p.filename().string();
  }
  return v;
}

namespace {

/// The blocks of one report section, in order.
struct Section {
  std::vector<Block> blocks;
  void heading(std::string text) { blocks.push_back({Block::kHeading, std::move(text)}); }
  void paragraph(std::string text) { blocks.push_back({Block::kParagraph, std::move(text)}); }
  /// `file` is relative to the report; write_report lists every image in the summary.
  void image(std::string caption, std::string file) {
    blocks.push_back({Block::kImage, std::move(caption), std::move(file)});
  }
  void table(Table t) { blocks.push_back({Block::kTable, "", "", std::move(t)}); }
  void list(std::vector<std::string> items) {
    Block b{Block::kList};
    b.items = std::move(items);
    blocks.push_back(std::move(b));
  }
};

/// The variants with closed-loop results and the union of their tasks, which the success,
/// comparison, episode-length and closest-approach sections all lay out the same way.
struct EvaluatedTasks {
  std::vector<const ReportVariant*> variants;
  std::vector<std::string> tasks;  ///< as the first variant lists them, then any others
  std::map<std::string, std::string> category;  ///< task -> category ("" if none)
  std::vector<std::string> categories;          ///< the non-empty ones, in task order

  explicit EvaluatedTasks(const std::vector<ReportVariant>& all) {
    for (const auto& v : all)
      if (v.results && !v.results->tasks.empty()) variants.push_back(&v);
    for (const auto* v : variants)
      for (const auto& t : v->results->tasks) {
        if (!category.count(t.task)) tasks.push_back(t.task);
        if (!t.category.empty() || !category.count(t.task)) category[t.task] = t.category;
      }
    for (const auto& t : tasks)
      if (!category.at(t).empty() &&
          std::find(categories.begin(), categories.end(), category.at(t)) == categories.end())
        categories.push_back(category.at(t));
  }

  /// One row per task ("Task" [, "Category"], then one column per variant): cell(variant, task),
  /// or "–" where it gives none. With skip_empty, rows without any cell are left out.
  template <class Cell>
  void add_task_rows(Table& t, bool with_category, bool skip_empty, Cell cell) const {
    for (const auto& task : tasks) {
      std::vector<std::string> row = {task};
      if (with_category) row.push_back(category.at(task));
      bool any = false;
      for (const auto* v : variants) {
        const std::optional<std::string> text = cell(*v, task);
        any = any || text.has_value();
        row.push_back(text.value_or("–"));
      }
      if (any || !skip_empty) t.add(row);
    }
  }

  static const TaskResult* find(const ReportVariant& v, const std::string& task) {
    for (const auto& t : v.results->tasks)
      if (t.task == task) return &t;
    return nullptr;
  }

  /// Mean of a category's task rates ("": all tasks) with the pooled Wilson interval.
  SuccessStats average(const ReportVariant& v, const std::string& cat) const {
    std::vector<TaskStats> members;
    for (const auto& task : tasks)
      if (cat.empty() || category.at(task) == cat)
        if (const TaskResult* r = find(v, task)) members.push_back({task, r->stats});
    return average_over_tasks(members);
  }
};

std::vector<Block> preamble_section(const std::vector<ReportVariant>& variants) {
  std::string labels;
  for (const auto& v : variants) labels += (labels.empty() ? "" : ", ") + v.label;
  Section s;
  s.paragraph("Generated by pmp on " + utc_now() + ". Variants: " + labels + ".");
  return s.blocks;
}

/// The success table in the paper's layout (tasks as rows, category and overall averages
/// last) and its grouped bar chart, OUT/success.png. Fills `rates` per category and "all".
std::vector<Block> success_section(const EvaluatedTasks& e, const fs::path& out,
                                   std::map<std::string, std::map<std::string, double>>& rates) {
  Section s;
  if (e.variants.empty()) return s.blocks;
  s.heading("Closed-loop success");
  Table t;
  std::vector<std::string> header = {"Task", "Category"};
  for (const auto* v : e.variants) header.push_back(v->label);
  t.add(header);
  e.add_task_rows(
      t, /*with_category=*/true, /*skip_empty=*/false,
      [&](const ReportVariant& v, const std::string& task) -> std::optional<std::string> {
        const TaskResult* r = e.find(v, task);
        if (!r) return std::nullopt;
        return success_cell(r->stats);
      });
  if (e.categories.size() > 1) {
    for (const auto& cat : e.categories) {
      std::vector<std::string> row = {cat + " tasks (average)", cat};
      for (const auto* v : e.variants) {
        const SuccessStats a = e.average(*v, cat);
        row.push_back(success_cell(a));
        rates[cat][v->label] = a.rate;
      }
      t.add(row, true);
    }
  }
  std::vector<std::string> avg = {"Average", ""};
  for (const auto* v : e.variants) {
    const SuccessStats a = e.average(*v, "");
    avg.push_back(success_cell(a));
    rates["all"][v->label] = a.rate;
  }
  t.add(avg, true);
  int64_t min_n = INT64_MAX, max_n = 0;
  for (const auto* v : e.variants)
    for (const auto& r : v->results->tasks)
      min_n = std::min(min_n, r.stats.episodes), max_n = std::max(max_n, r.stats.episodes);
  s.paragraph("Success rate in percent with its 95 % Wilson score interval; " +
              (min_n == max_n ? std::to_string(min_n)
                              : std::to_string(min_n) + "–" + std::to_string(max_n)) +
              " episodes per task and variant. Averages are the mean of the task rates "
              "(interval: pooled episodes).");
  s.table(std::move(t));

  // Grouped bars: tasks (+ average) x variants.
  plot::BarChart bars;
  bars.title = "Success rate per task (95% Wilson intervals)";
  bars.y_label = "success rate";
  bars.groups = e.tasks;
  bars.groups.push_back("average");
  bars.y_min = 0;
  bars.y_max = 1.05;
  for (const auto* v : e.variants) {
    bars.variants.push_back(v->label);
    std::vector<plot::Bar> row;
    for (const auto& task : e.tasks) {
      const TaskResult* r = e.find(*v, task);
      row.push_back(r ? plot::Bar{r->stats.rate, r->stats.ci.lo, r->stats.ci.hi} : plot::Bar{});
    }
    const SuccessStats a = e.average(*v, "");
    row.push_back({a.rate, a.ci.lo, a.ci.hi});
    bars.bars.push_back(std::move(row));
  }
  plot::write_bar_chart(bars, out / "success.png");
  s.image("Success rate per task and variant; error bars: 95 % Wilson intervals.", "success.png");
  return s.blocks;
}

/// Per category, the variants ordered by mean success (only with two or more variants).
std::vector<Block> comparison_section(
    const EvaluatedTasks& e, const std::map<std::string, std::map<std::string, double>>& rates) {
  Section s;
  if (e.variants.size() <= 1 || rates.empty()) return s.blocks;
  std::vector<std::string> items;
  std::vector<std::string> order_of = e.categories;
  order_of.push_back("all");
  for (const auto& cat : order_of) {
    if (!rates.count(cat)) continue;
    // Best first; ties keep the variants' order.
    std::vector<std::pair<double, std::string>> order;
    for (const auto* v : e.variants) order.emplace_back(rates.at(cat).at(v->label), v->label);
    std::stable_sort(order.begin(), order.end(),
                     [](const auto& x, const auto& y) { return x.first > y.first; });
    std::string item = (cat == "all" ? std::string("All tasks") : cat + " tasks") + ": ";
    for (size_t i = 0; i < order.size(); ++i) {
      if (i > 0) item += percent(order[i].first) == percent(order[i - 1].first) ? " = " : " > ";
      item += order[i].second + " " + percent(order[i].first) + " %";
    }
    items.push_back(item);
  }
  s.heading("How the variants compare");
  s.paragraph(
      "Variants ordered by mean success over each category's tasks (see the table "
      "for intervals: differences inside overlapping intervals are not resolved by "
      "this many episodes).");
  s.list(std::move(items));
  return s.blocks;
}

/// A "Task | variant..." header row.
std::vector<std::string> task_header(const EvaluatedTasks& e) {
  std::vector<std::string> header = {"Task"};
  for (const auto* v : e.variants) header.push_back(v->label);
  return header;
}

std::vector<Block> episode_length_section(const EvaluatedTasks& e) {
  Section s;
  if (e.variants.empty()) return s.blocks;
  Table len;
  len.add(task_header(e));
  e.add_task_rows(
      len, /*with_category=*/false, /*skip_empty=*/false,
      [&](const ReportVariant& v, const std::string& task) -> std::optional<std::string> {
        const TaskResult* r = e.find(v, task);
        if (!r) return std::nullopt;
        const SuccessStats& st = r->stats;
        return fixed(st.mean_steps, 1) +
               (st.mean_steps_success > 0 ? " (" + fixed(st.mean_steps_success, 1) + ")" : "");
      });
  s.heading("Episode length");
  s.paragraph("Mean control steps per episode (in brackets: over successful episodes only).");
  s.table(std::move(len));
  return s.blocks;
}

/// Closest approach to the named object, for the tasks that name a movable one.
std::vector<Block> closest_approach_section(const EvaluatedTasks& e) {
  Section s;
  Table near;
  near.add(task_header(e));
  e.add_task_rows(
      near, /*with_category=*/false, /*skip_empty=*/true,
      [&](const ReportVariant& v, const std::string& task) -> std::optional<std::string> {
        const double d = median_target_distance(v.results->episodes, task);
        if (d < 0) return std::nullopt;
        return fixed(d * 100, 1);
      });
  if (near.rows.size() <= 1) return s.blocks;
  s.heading("Closest approach to the target");
  s.paragraph(
      "Median over episodes of the closest the gripper came to the object the instruction "
      "names, cm (the scripted expert: ~0.2). Far values mean the policy went for the "
      "wrong object or place; a few cm, that it reached the right one imprecisely.");
  s.table(std::move(near));
  return s.blocks;
}

/// CALVIN-style chain scores and OUT/chains.png.
std::vector<Block> chains_section(const std::vector<ReportVariant>& variants, const fs::path& out) {
  Section s;
  std::vector<const ReportVariant*> chained;
  for (const auto& v : variants)
    if (v.results && v.results->chain) chained.push_back(&v);
  if (chained.empty()) return s.blocks;
  s.heading("Instruction chains");
  int length = 0;
  for (const auto* v : chained) length = std::max(length, v->results->chain->length);
  Table t;
  std::vector<std::string> header = {"Variant", "chains"};
  for (int i = 1; i <= length; ++i) header.push_back(std::to_string(i) + " in a row");
  header.push_back("average length");
  t.add(header);
  plot::LineChart chart{
      "Instructions completed in a row", "instructions in a row", "fraction of chains", false, {}};
  for (const auto* v : chained) {
    const ChainStats& c = *v->results->chain;
    std::vector<std::string> row = {v->label, std::to_string(c.chains)};
    plot::Series series{v->label, {}, {}};
    for (int i = 0; i < length; ++i) {
      const double at = i < int(c.success_at.size()) ? c.success_at[size_t(i)] : kNaN;
      row.push_back(std::isfinite(at) ? percent(at) + " %" : "–");
      series.x.push_back(i + 1);
      series.y.push_back(at);
    }
    row.push_back(fixed(c.average_length, 2));
    t.add(row);
    chart.series.push_back(std::move(series));
  }
  s.paragraph("CALVIN-style scoring: each chain gives up to " + std::to_string(length) +
              " instructions in a row and stops at the first failure; the average length is "
              "the mean number completed.");
  s.table(std::move(t));
  plot::write_line_chart(chart, out / "chains.png", 640, 400);
  s.image("Fraction of chains completing at least k instructions in a row.", "chains.png");
  return s.blocks;
}

/// Training summary table and the loss curves (OUT/loss.png, val_loss.png, val_action_mse.png).
std::vector<Block> training_section(const std::vector<ReportVariant>& variants,
                                    const fs::path& out) {
  Section s;
  std::vector<const ReportVariant*> trained;
  for (const auto& v : variants)
    if (!v.metrics.empty()) trained.push_back(&v);
  if (trained.empty()) return s.blocks;
  s.heading("Training");
  Table t;
  t.add({"Variant", "steps", "final loss", "best val loss", "final val action MSE",
         "train time (s)", "samples/s"});
  for (const auto* v : trained) {
    double seconds = 0, rate = 0;
    int64_t rate_n = 0;
    for (const auto& r : v->metrics) {
      if (std::isfinite(r.step_s)) seconds += r.step_s;
      if (std::isfinite(r.samples_per_s)) rate += r.samples_per_s, ++rate_n;
    }
    t.add({v->label, std::to_string(v->metrics.back().step),
           general(tail_mean(v->metrics, &MetricsRow::loss, 0.05)),
           general(min_of(v->metrics, &MetricsRow::val_loss)),
           general(last_of(v->metrics, &MetricsRow::val_action_mse)),
           seconds > 0 ? fixed(seconds, 1) : "–", rate_n ? fixed(rate / double(rate_n), 1) : "–"});
  }
  s.paragraph(
      "Final loss: mean denoising loss over the last 5 % of logged steps; validation "
      "uses the EMA weights on held-out episodes.");
  s.table(std::move(t));
  if (metric_chart(trained, &MetricsRow::loss, "Training loss (moving average)", "loss", true,
                   out / "loss.png"))
    s.image("Training denoising loss per step (moving average over 2 % of the steps).", "loss.png");
  if (metric_chart(trained, &MetricsRow::val_loss, "Validation loss", "val loss", false,
                   out / "val_loss.png"))
    s.image("Validation denoising loss (EMA weights, held-out episodes).", "val_loss.png");
  if (metric_chart(trained, &MetricsRow::val_action_mse, "Validation action-chunk MSE",
                   "MSE (normalised)", false, out / "val_action_mse.png"))
    s.image("MSE of sampled action chunks against the held-out demonstrations.",
            "val_action_mse.png");
  return s.blocks;
}

std::vector<Block> latency_section(const std::vector<ReportVariant>& variants) {
  Section s;
  std::vector<const ReportVariant*> timed;
  for (const auto& v : variants)
    if (v.results && v.results->act_ms.count > 0) timed.push_back(&v);
  if (timed.empty()) return s.blocks;
  s.heading("Latency");
  Table t;
  t.add({"Variant", "chunks", "act median (ms)", "act p99 (ms)", "model median (ms)",
         "model p99 (ms)", "threads"});
  for (const auto* v : timed) {
    const auto& r = *v->results;
    t.add({v->label, std::to_string(r.act_ms.count), fixed(r.act_ms.median, 2),
           fixed(r.act_ms.p99, 2), r.model_ms.count ? fixed(r.model_ms.median, 2) : "–",
           r.model_ms.count ? fixed(r.model_ms.p99, 2) : "–",
           r.settings.threads > 0 ? std::to_string(r.settings.threads) : "–"});
  }
  s.paragraph(
      "Time per action-chunk request during the closed-loop rollouts, batch 1 "
      "(act: observation preparation + model; model: encoders, denoising steps, "
      "un-normalisation). Rollouts ran in parallel, so these include contention.");
  s.table(std::move(t));
  return s.blocks;
}

/// The scalar offline metrics, one column per figure any variant reports.
std::vector<Block> offline_section(const std::vector<ReportVariant>& variants) {
  Section s;
  std::vector<std::pair<const ReportVariant*, std::vector<std::pair<std::string, double>>>> rows;
  std::vector<std::string> keys;
  for (const auto& v : variants) {
    if (!v.results || !v.results->offline) continue;
    rows.emplace_back(&v, scalar_metrics(*v.results->offline));
    for (const auto& [k, value] : rows.back().second)
      if (std::find(keys.begin(), keys.end(), k) == keys.end()) keys.push_back(k);
  }
  if (rows.empty()) return s.blocks;
  s.heading("Offline evaluation");
  Table t;
  std::vector<std::string> header = {"Variant"};
  header.insert(header.end(), keys.begin(), keys.end());
  t.add(header);
  for (const auto& [v, metrics] : rows) {
    std::vector<std::string> row = {v->label};
    for (const auto& k : keys) {
      const auto it =
          std::find_if(metrics.begin(), metrics.end(), [&](const auto& m) { return m.first == k; });
      row.push_back(it != metrics.end() ? general(it->second) : "–");
    }
    t.add(row);
  }
  s.table(std::move(t));
  return s.blocks;
}

/// Copies the saved rollout pictures to OUT/rollouts/<variant>/ and shows the PNGs and GIFs;
/// a missing one is skipped with a warning.
std::vector<Block> rollouts_section(const std::vector<ReportVariant>& variants, const fs::path& out,
                                    std::vector<std::string>& warnings) {
  Section s;
  for (const auto& v : variants) {
    if (!v.results) continue;
    for (const auto& m : v.results->rollouts) {
      for (const auto& file : m.files) {
        const fs::path src = v.eval_dir / file;
        std::error_code ec;
        if (!fs::is_regular_file(src, ec)) {
          warnings.push_back(src.string() + ": rollout picture missing, skipped");
          continue;
        }
        const fs::path rel = fs::path("rollouts") / slug(v.label) / fs::path(file).filename();
        fs::create_directories((out / rel).parent_path());
        std::ifstream in(src, std::ios::binary);
        std::stringstream bytes;
        bytes << in.rdbuf();
        pmp::write_file_atomic_or_throw(out / rel, bytes.str());
        if (s.blocks.empty()) {  // the heading comes with the first picture copied
          s.heading("Example rollouts");
          s.paragraph(
              "Frames of saved rollouts: RGB, depth (near blue, far red) and the point "
              "map (x, y, z as red, green, blue) of each camera.");
        }
        const std::string ext = fs::path(file).extension().string();
        if (ext == ".png" || ext == ".gif")
          s.image(v.label + ": " + m.task + ", seed " + std::to_string(m.seed) + ", " +
                      (m.success ? "success" : "failure"),
                  rel.string());
      }
    }
  }
  return s.blocks;
}

/// Where each variant came from and how it was evaluated.
std::vector<Block> inputs_section(const std::vector<ReportVariant>& variants) {
  std::vector<std::string> items;
  for (const auto& v : variants) {
    std::string item = v.label + ":";
    if (!v.run_dir.empty()) item += " run " + v.run_dir.string() + ";";
    if (v.results) {
      item += " eval " + v.eval_dir.string() + " (" + v.results->policy;
      if (v.results->checkpoint && v.results->checkpoint->step)
        item += ", checkpoint step " + std::to_string(*v.results->checkpoint->step);
      item += "; settings " + to_json(v.results->settings).dump() + ")";
    }
    items.push_back(item);
  }
  Section s;
  s.heading("Inputs");
  s.list(std::move(items));
  return s.blocks;
}

std::vector<Block> warnings_section(const std::vector<std::string>& warnings) {
  Section s;
  if (warnings.empty()) return s.blocks;
  s.heading("Warnings");
  s.list(warnings);
  return s.blocks;
}

}  // namespace

ReportSummary write_report(const ReportOptions& options) {
  if (options.inputs.empty()) throw std::invalid_argument("pmp report: no inputs");
  if (!options.labels.empty() && options.labels.size() != options.inputs.size())
    throw std::invalid_argument("pmp report: " + std::to_string(options.labels.size()) +
                                " labels for " + std::to_string(options.inputs.size()) + " inputs");
  ReportSummary summary;
  std::vector<ReportVariant> variants;
  std::set<std::string> seen;
  for (size_t i = 0; i < options.inputs.size(); ++i) {
    variants.push_back(load_variant(
        options.inputs[i], options.labels.empty() ? "" : options.labels[i], &summary.warnings));
    if (!seen.insert(variants.back().label).second)
      throw std::invalid_argument("pmp report: two inputs are labelled '" + variants.back().label +
                                  "' (give --labels)");
    summary.variants.push_back(variants.back().label);
  }
  fs::create_directories(options.out);

  // Sections in report order; they write their plots as they go. Warnings is last, as the
  // rollouts section adds to them.
  const EvaluatedTasks evaluated(variants);
  std::vector<Block> blocks;
  auto append = [&blocks](std::vector<Block> section) {
    for (auto& b : section) blocks.push_back(std::move(b));
  };
  append(preamble_section(variants));
  append(success_section(evaluated, options.out, summary.category_rates));
  append(comparison_section(evaluated, summary.category_rates));
  append(episode_length_section(evaluated));
  append(closest_approach_section(evaluated));
  append(chains_section(variants, options.out));
  append(training_section(variants, options.out));
  append(latency_section(variants));
  append(offline_section(variants));
  append(rollouts_section(variants, options.out, summary.warnings));
  append(inputs_section(variants));
  append(warnings_section(summary.warnings));

  for (const Block& b : blocks)
    if (b.kind == Block::kImage) summary.images.push_back(options.out / b.path);
  summary.markdown = options.out / "report.md";
  summary.html = options.out / "report.html";
  pmp::write_file_atomic_or_throw(summary.markdown, to_markdown(options.title, blocks));
  pmp::write_file_atomic_or_throw(summary.html, to_html(options.title, blocks));
  return summary;
}

}  // namespace pmp::evaluate
