// cpp-httplib wiring of the viewer: routes, the token and Host checks, the response cache and
// the limit on concurrent decoding.
#include "pmp/view/server.hpp"

#include <httplib.h>
#include <sys/socket.h>

#include <condition_variable>
#include <list>
#include <mutex>
#include <semaphore>
#include <thread>
#include <unordered_map>

#include "assets.hpp"
#include "dataset_pages.hpp"
#include "frames.hpp"
#include "pmp/formats/dataset.hpp"
#include "results_pages.hpp"

namespace pmp::view {

using nlohmann::json;

namespace detail {

/// Encoded replies by request (path and sorted query), least recently used evicted first.
class ReplyCache {
 public:
  explicit ReplyCache(size_t capacity) : capacity_(capacity) {}

  bool get(const std::string& key, Reply& out) {
    std::lock_guard lock(mutex_);
    auto it = index_.find(key);
    if (it == index_.end()) return false;
    order_.splice(order_.begin(), order_, it->second);
    out = it->second->second;
    return true;
  }
  void put(const std::string& key, const Reply& reply) {
    const size_t size = reply.body.size() + key.size();
    if (size > capacity_ / 4) return;  // one huge reply must not flush everything else
    std::lock_guard lock(mutex_);
    if (index_.count(key)) return;
    order_.emplace_front(key, reply);
    index_[key] = order_.begin();
    bytes_ += size;
    while (bytes_ > capacity_ && !order_.empty()) {
      auto& last = order_.back();
      bytes_ -= last.second.body.size() + last.first.size();
      index_.erase(last.first);
      order_.pop_back();
    }
  }

  void clear() {
    std::lock_guard lock(mutex_);
    order_.clear();
    index_.clear();
    bytes_ = 0;
  }

 private:
  size_t capacity_, bytes_ = 0;
  std::mutex mutex_;
  std::list<std::pair<std::string, Reply>> order_;
  std::unordered_map<std::string, std::list<std::pair<std::string, Reply>>::iterator> index_;
};

}  // namespace detail

namespace {

std::string host_name_of(const std::string& host_header) {
  if (!host_header.empty() && host_header[0] == '[') {
    const size_t close = host_header.find(']');
    return close == std::string::npos ? host_header : host_header.substr(0, close + 1);
  }
  return host_header.substr(0, host_header.find(':'));
}

}  // namespace

bool is_loopback_host(const std::string& host) {
  return host == "localhost" || host == "::1" || host == "[::1]" || host.rfind("127.", 0) == 0;
}

int64_t parse_integer(const std::string& text, const std::string& what) {
  size_t used = 0;
  long long v = 0;
  try {
    v = std::stoll(text, &used, 10);
  } catch (const std::exception&) {
    used = 0;
  }
  if (text.empty() || used != text.size())
    throw HttpError(400, what + ": expected an integer, got '" + text + "'");
  return v;
}

int64_t Query::integer(const std::string& name, int64_t lo, int64_t hi, int64_t fallback) const {
  auto it = params_.find(name);
  if (it == params_.end()) return fallback;
  const int64_t v = parse_integer(it->second, "query parameter '" + name + "'");
  if (v < lo || v > hi)
    throw HttpError(400, "query parameter '" + name + "': " + std::to_string(v) + " is outside [" +
                             std::to_string(lo) + ", " + std::to_string(hi) + "]");
  return v;
}

int64_t Query::required_integer(const std::string& name, int64_t lo, int64_t hi) const {
  if (!has(name)) throw HttpError(400, "query parameter '" + name + "' is required");
  return integer(name, lo, hi, 0);
}

struct ViewServer::Impl {
  ViewOptions options;
  std::vector<Source> sources;
  httplib::Server http;
  int port = 0;
  std::thread listener;
  std::mutex mutex;
  std::condition_variable ended_cv;
  bool ended = false;
  detail::ReplyCache cache;
  std::counting_semaphore<1024> decode_slots;
  // Datasets open on first use; an open that fails is retried on the next request. A newer
  // committed version (`pmp preprocess` run while viewing) replaces the open one, checked at
  // most once a second; requests in flight finish on the version they started with.
  struct OpenDataset {
    std::shared_ptr<DatasetPages> pages;
    std::chrono::steady_clock::time_point checked;
  };
  std::mutex datasets_mutex;
  std::map<int, OpenDataset> datasets;

  Impl(ViewOptions o, std::vector<Source> s, int slots)
      : options(std::move(o)),
        sources(std::move(s)),
        cache(options.cache_bytes),
        decode_slots(slots) {}

  const Source& source(const std::string& id_text, SourceKind kind) {
    const int64_t id = parse_integer(id_text, "source id");
    if (id < 0 || id >= static_cast<int64_t>(sources.size()))
      throw HttpError(404, "source " + id_text + " does not exist (" +
                               std::to_string(sources.size()) + " sources)");
    const Source& s = sources[size_t(id)];
    if (s.kind != kind)
      throw HttpError(404, "source " + id_text + " is a " + source_kind_name(s.kind) + ", not a " +
                               source_kind_name(kind));
    return s;
  }

  std::shared_ptr<DatasetPages> dataset(const std::string& id_text) {
    const Source& s = source(id_text, SourceKind::kDataset);
    std::lock_guard lock(datasets_mutex);
    OpenDataset& open = datasets[s.id];
    const auto now = std::chrono::steady_clock::now();
    if (!open.pages) {
      open.pages = std::make_shared<DatasetPages>(s.path.string());
      open.checked = now;
    } else if (now - open.checked > std::chrono::seconds(1)) {
      open.checked = now;
      const auto versions = formats::list_versions(s.path);
      if (!versions.empty() && versions.back() > open.pages->version()) {
        open.pages = std::make_shared<DatasetPages>(s.path.string());
        cache.clear();  // answers of the old version must not be served for the new one
      }
    }
    return open.pages;
  }

  json sources_json() const {
    json list = json::array();
    for (const auto& s : sources)
      list.push_back({{"id", s.id},
                      {"kind", source_kind_name(s.kind)},
                      {"path", s.relative},
                      {"name", s.relative == "." ? s.path.filename().string() : s.relative}});
    return {{"root", options.root.string()}, {"sources", list}};
  }
};

namespace {

std::string cache_key(const httplib::Request& req) {
  std::map<std::string, std::string> sorted;
  for (const auto& [k, v] : req.params)
    if (k != "token") sorted.emplace(k, v);
  std::string key = req.path;
  for (const auto& [k, v] : sorted) key += "&" + k + "=" + v;
  return key;
}

Query query_of(const httplib::Request& req) {
  std::map<std::string, std::string> params;
  for (const auto& [k, v] : req.params) params.emplace(k, v);  // the first of repeated names
  return Query(std::move(params));
}

void write_reply(httplib::Response& res, const Reply& r) {
  res.status = r.status;
  for (const auto& [k, v] : r.headers) res.set_header(k, v);
  if (!r.headers.empty()) {
    std::string exposed;
    for (const auto& [k, v] : r.headers) exposed += (exposed.empty() ? "" : ", ") + k;
    res.set_header("Access-Control-Expose-Headers", exposed);
  }
  res.set_header("Cache-Control", r.cacheable ? "no-cache" : "no-store");
  res.set_content(r.body, r.content_type);
}

/// A strong validator of the answer, body and X-Pmp headers (FNV-1a, 64 bits): the browser
/// revalidates cacheable answers (a newer dataset version may change them) and gets 304
/// without the body when nothing changed.
std::string etag_of(const Reply& r) {
  uint64_t h = 1469598103934665603ull;
  auto mix = [&](const std::string& bytes) {
    for (unsigned char c : bytes) h = (h ^ c) * 1099511628211ull;
    h = (h ^ 0xff) * 1099511628211ull;  // a separator, so that parts cannot run together
  };
  mix(r.body);
  for (const auto& [k, v] : r.headers) {
    mix(k);
    mix(v);
  }
  char buf[24];
  std::snprintf(buf, sizeof buf, "\"%016llx\"", static_cast<unsigned long long>(h));
  return buf;
}

/// The reply, or 304 Not Modified when the browser already holds these bytes.
void send_reply(const httplib::Request& req, httplib::Response& res, const Reply& r) {
  for (const auto& [k, v] : r.headers)
    if (k == "ETag" && req.get_header_value("If-None-Match") == v) {
      res.status = 304;
      res.set_header("ETag", v);
      res.set_header("Cache-Control", "no-cache");
      return;
    }
  write_reply(res, r);
}

void write_error(httplib::Response& res, int status, const std::string& message) {
  Reply r;
  r.status = status;
  r.body = json{{"error", message}, {"status", status}}.dump(-1, ' ', false,
                                                             json::error_handler_t::replace);
  write_reply(res, r);
}

}  // namespace

ViewServer::ViewServer(std::unique_ptr<Impl> impl) : impl_(std::move(impl)) {}

ViewServer::~ViewServer() { stop(); }

Result<std::unique_ptr<ViewServer>> ViewServer::start(ViewOptions options) {
  if (!is_loopback_host(options.host) && options.token.empty())
    return make_error(StatusCode::kInvalidArgument,
                      "--host " + options.host +
                          " would serve the data beyond this machine: give --token T (every "
                          "request must then carry it)");
  if (options.port < 0 || options.port > 65535)
    return make_error(StatusCode::kInvalidArgument,
                      "--port " + std::to_string(options.port) + " is outside [0, 65535]");
  if (options.threads < 2 || options.max_points < 1)
    return make_error(StatusCode::kInvalidArgument, "threads must be >= 2, max_points >= 1");
  auto sources = discover_sources(options.root, options.catalog);
  if (!sources.ok()) return sources.status();
  int slots = options.decode_slots > 0 ? options.decode_slots
                                       : static_cast<int>(std::thread::hardware_concurrency());
  slots = std::clamp(slots, 1, 1024);
  auto impl = std::make_unique<Impl>(std::move(options), std::move(sources).value(), slots);
  Impl* s = impl.get();
  auto& http = s->http;
  const size_t threads = static_cast<size_t>(s->options.threads);
  http.new_task_queue = [threads] { return new httplib::ThreadPool(threads); };
  // Short keep-alive: an idle tab's connections give their threads back quickly.
  http.set_keep_alive_timeout(2);
  http.set_keep_alive_max_count(1000);
  http.set_read_timeout(10);
  // Without it, a small answer on a keep-alive connection waits for the browser's delayed
  // ACK (Nagle): 44 ms per request measured, instead of under 1 ms.
  http.set_tcp_nodelay(true);
  http.set_payload_max_length(1 << 16);  // read-only: no request carries a body
  // SO_REUSEADDR only: httplib's default also sets SO_REUSEPORT, with which a second viewer
  // on a busy port would bind too and share its connections instead of failing.
  http.set_socket_options([](int sock) {
    int yes = 1;
    setsockopt(sock, SOL_SOCKET, SO_REUSEADDR, &yes, sizeof yes);
  });

  http.set_pre_routing_handler([s](const httplib::Request& req, httplib::Response& res) {
    if (req.method != "GET" && req.method != "HEAD") {
      write_error(res, 405, "the viewer is read-only: " + req.method + " is not allowed");
      return httplib::Server::HandlerResponse::Handled;
    }
    // Without a token, only requests addressed to this machine by name are answered: a web
    // page elsewhere cannot reach the server through a DNS name that resolves to 127.0.0.1.
    if (s->options.token.empty()) {
      const std::string host = host_name_of(req.get_header_value("Host"));
      if (!host.empty() && !is_loopback_host(host) && host != s->options.host) {
        write_error(res, 403, "Host '" + host + "' refused: open the URL pmp view printed");
        return httplib::Server::HandlerResponse::Handled;
      }
    }
    if (!s->options.token.empty() && req.path.rfind("/api/", 0) == 0) {
      const std::string given = req.has_param("token") ? req.get_param_value("token")
                                                       : req.get_header_value("X-Pmp-Token");
      if (given != s->options.token) {
        write_error(res, 401,
                    given.empty() ? "this server needs its token (?token=...)" : "wrong token");
        return httplib::Server::HandlerResponse::Handled;
      }
    }
    return httplib::Server::HandlerResponse::Unhandled;
  });

  // Each API route: cached replies first, then the work under a decode slot. Errors become
  // JSON with a 4xx (bad request) or 500 (data that cannot be read) status; nothing escapes.
  auto api = [s](auto fn, bool decodes = true) {
    return [s, fn, decodes](const httplib::Request& req, httplib::Response& res) {
      const std::string key = cache_key(req);
      Reply reply;
      if (s->cache.get(key, reply)) {
        send_reply(req, res, reply);
        return;
      }
      try {
        if (decodes) {
          s->decode_slots.acquire();
          struct Release {
            Impl* s;
            ~Release() { s->decode_slots.release(); }
          } release{s};
          reply = fn(req);
        } else {
          reply = fn(req);
        }
      } catch (const HttpError& e) {
        write_error(res, e.status, e.what());
        return;
      } catch (const std::exception& e) {
        write_error(res, 500, e.what());
        return;
      }
      if (reply.cacheable && reply.status == 200) {
        reply.headers.emplace_back("ETag", etag_of(reply));
        s->cache.put(key, reply);
      }
      send_reply(req, res, reply);
    };
  };
  using Req = httplib::Request;

  http.Get("/api/sources", api([s](const Req&) { return json_reply(s->sources_json()); }, false));
  http.Get("/api/colormap.png", api([](const Req&) { return depth_colormap_png(); }, false));
  http.Get(R"(/api/ds/([^/]+)/info)",
           api([s](const Req& r) { return s->dataset(r.matches[1])->info(); }));
  http.Get(R"(/api/ds/([^/]+)/episodes)",
           api([s](const Req& r) { return s->dataset(r.matches[1])->episodes(query_of(r)); }));
  http.Get(R"(/api/ds/([^/]+)/verify)",
           api([s](const Req& r) { return s->dataset(r.matches[1])->verify(); }, false));
  http.Get(R"(/api/ds/([^/]+)/episode/([^/]+))", api([s](const Req& r) {
             return s->dataset(r.matches[1])->episode(parse_integer(r.matches[2], "episode"));
           }));
  http.Get(R"(/api/ds/([^/]+)/episode/([^/]+)/(image|series|step|cloud))", api([s](const Req& r) {
             auto ds = s->dataset(r.matches[1]);
             const int64_t e = parse_integer(r.matches[2], "episode");
             const std::string what = r.matches[3];
             const Query q = query_of(r);
             if (what == "image") return ds->image(e, q);
             if (what == "series") return ds->series(e, q);
             if (what == "step") return ds->step(e, q);
             return ds->cloud(e, q, s->options.max_points);
           }));
  http.Get(R"(/api/run/([^/]+))", api([s](const Req& r) {
             return run_page(s->source(r.matches[1], SourceKind::kRun).path);
           }));
  http.Get(R"(/api/eval/([^/]+))", api([s](const Req& r) {
             return eval_page(s->source(r.matches[1], SourceKind::kEval).path);
           }));
  http.Get(R"(/api/file/([^/]+))",
           api(
               [s](const Req& r) {
                 const int64_t id = parse_integer(r.matches[1], "source id");
                 if (id < 0 || id >= int64_t(s->sources.size()))
                   throw HttpError(404, "source " + std::string(r.matches[1]) + " does not exist");
                 return file_under(s->sources[size_t(id)].path, r.get_param_value("path"));
               },
               false));
  http.Get(R"(/api/.*)", [](const Req& req, httplib::Response& res) {
    write_error(res, 404, "no API endpoint " + req.path + " (see view/README.md)");
  });
  http.Get(R"(/([A-Za-z0-9_.\-]*))", [](const Req& req, httplib::Response& res) {
    std::string name = req.matches[1];
    if (name.empty()) name = "index.html";
    const Asset* asset = find_asset(name);
    if (!asset) {
      write_error(res, 404, "no page file " + req.path);
      return;
    }
    std::string type = "text/plain";
    if (name.ends_with(".html")) type = "text/html; charset=utf-8";
    if (name.ends_with(".js")) type = "text/javascript; charset=utf-8";
    if (name.ends_with(".css")) type = "text/css; charset=utf-8";
    // Nothing outside this server may be loaded by the page.
    res.set_header("Content-Security-Policy",
                   "default-src 'self'; img-src 'self' blob: data:; style-src 'self' "
                   "'unsafe-inline'; script-src 'self'");
    res.set_header("Cache-Control", "no-cache");
    res.set_content(asset->bytes.data(), asset->bytes.size(), type);
  });
  http.set_error_handler([](const Req& req, httplib::Response& res) {
    if (res.body.empty()) write_error(res, res.status, "no such page " + req.path);
  });

  const std::string host = s->options.host == "localhost" ? "127.0.0.1" : s->options.host;
  s->port = s->options.port == 0
                ? http.bind_to_any_port(host)
                : (http.bind_to_port(host, s->options.port) ? s->options.port : -1);
  if (s->port <= 0)
    return make_error(StatusCode::kIoError, "cannot listen on " + s->options.host + ":" +
                                                std::to_string(s->options.port) +
                                                " (in use? try --port 0 for any free port)");
  s->listener = std::thread([s] {
    s->http.listen_after_bind();
    std::lock_guard lock(s->mutex);
    s->ended = true;
    s->ended_cv.notify_all();
  });
  return std::unique_ptr<ViewServer>(new ViewServer(std::move(impl)));
}

int ViewServer::port() const { return impl_->port; }

std::string ViewServer::url() const {
  std::string host = impl_->options.host;
  if (host == "0.0.0.0" || host == "::") host = "127.0.0.1";
  if (host.find(':') != std::string::npos && host[0] != '[') host = "[" + host + "]";
  std::string u = "http://" + host + ":" + std::to_string(impl_->port) + "/";
  if (!impl_->options.token.empty()) u += "?token=" + impl_->options.token;
  return u;
}

const std::vector<Source>& ViewServer::sources() const { return impl_->sources; }

void ViewServer::wait() {
  std::unique_lock lock(impl_->mutex);
  impl_->ended_cv.wait(lock, [&] { return impl_->ended; });
}

void ViewServer::stop() {
  if (!impl_) return;
  impl_->http.stop();
  if (impl_->listener.joinable()) impl_->listener.join();
}

}  // namespace pmp::view
