// Training checkpoint files (checkpoint.h).
#include "checkpoint.h"

#include <cmath>
#include <cstring>

#include "ssc/formats/error.h"

namespace ssc::train {

namespace {

constexpr char kMagic[9] = "SSCTRAIN";
constexpr uint64_t kMaxCount = uint64_t(1) << 32;

uint64_t fnv1a(const uint8_t* p, size_t n) {
  uint64_t h = 0xcbf29ce484222325ull;
  for (size_t i = 0; i < n; ++i) h = (h ^ p[i]) * 0x100000001b3ull;
  return h;
}

struct Writer {
  std::vector<uint8_t> b;
  template <class T>
  void pod(const T& v) {
    const auto* p = reinterpret_cast<const uint8_t*>(&v);
    b.insert(b.end(), p, p + sizeof(T));
  }
  void str(const std::string& s) {
    pod(uint64_t(s.size()));
    b.insert(b.end(), s.begin(), s.end());
  }
  template <class T>
  void vec(const std::vector<T>& v) {
    pod(uint64_t(v.size()));
    const auto* p = reinterpret_cast<const uint8_t*>(v.data());
    b.insert(b.end(), p, p + v.size() * sizeof(T));
  }
};

struct Reader {
  const std::string& name;
  const std::vector<uint8_t>& b;
  size_t pos = 0;
  size_t end = 0;
  void need(uint64_t n, const char* what) {
    if (n > end - pos) fail(name, std::string("truncated checkpoint (") + what + ")");
  }
  template <class T>
  T pod(const char* what) {
    need(sizeof(T), what);
    T v;
    std::memcpy(&v, b.data() + pos, sizeof(T));
    pos += sizeof(T);
    return v;
  }
  std::string str(const char* what) {
    const uint64_t n = pod<uint64_t>(what);
    need(n, what);
    std::string s(reinterpret_cast<const char*>(b.data() + pos), size_t(n));
    pos += size_t(n);
    return s;
  }
  template <class T>
  std::vector<T> vec(const char* what) {
    const uint64_t n = pod<uint64_t>(what);
    if (n > kMaxCount || n * sizeof(T) > end - pos) fail(name, std::string("truncated checkpoint (") + what + ")");
    std::vector<T> v(static_cast<size_t>(n));
    if (n > 0) std::memcpy(v.data(), b.data() + pos, size_t(n) * sizeof(T));  // an empty vector's data() may be null
    pos += size_t(n) * sizeof(T);
    return v;
  }
};

}  // namespace

std::vector<uint8_t> serialize_checkpoint(const Checkpoint& c) {
  Writer w;
  w.b.insert(w.b.end(), kMagic, kMagic + 8);
  w.pod(kCheckpointVersion);
  w.str(c.fingerprint);
  w.pod(c.step);
  w.pod(c.total_steps);
  w.pod(c.rng_state);
  w.pod(uint8_t(c.sgd_started));
  w.vec(c.order);
  w.pod(c.last_loss);
  w.pod(uint64_t(c.tensors.size()));
  for (const auto& t : c.tensors) {
    w.str(t.name);
    w.vec(t.value);
    w.vec(t.momentum);
  }
  w.pod(fnv1a(w.b.data(), w.b.size()));
  return std::move(w.b);
}

Checkpoint parse_checkpoint(const std::string& name, const std::vector<uint8_t>& bytes) {
  if (bytes.size() < 8 + 4 + 8 || std::memcmp(bytes.data(), kMagic, 8) != 0)
    fail(name, "not an ssc training checkpoint (bad magic or too short)");
  uint64_t stored;
  std::memcpy(&stored, bytes.data() + bytes.size() - 8, 8);
  Reader r{name, bytes, 8, bytes.size() - 8};
  const uint32_t version = r.pod<uint32_t>("version");
  if (version != kCheckpointVersion)
    fail(name, "checkpoint version " + std::to_string(version) + " is not supported (this trainer reads " +
                   std::to_string(kCheckpointVersion) + ")");
  if (fnv1a(bytes.data(), bytes.size() - 8) != stored) fail(name, "checkpoint is corrupt (hash mismatch)");
  Checkpoint c;
  c.fingerprint = r.str("fingerprint");
  c.step = r.pod<int64_t>("step");
  c.total_steps = r.pod<int64_t>("total steps");
  c.rng_state = r.pod<uint64_t>("rng state");
  c.sgd_started = r.pod<uint8_t>("optimiser flag") != 0;
  c.order = r.vec<int64_t>("data order");
  c.last_loss = r.pod<double>("last loss");
  const uint64_t n = r.pod<uint64_t>("tensor count");
  if (n > kMaxCount) fail(name, "checkpoint has an absurd tensor count");
  for (uint64_t i = 0; i < n; ++i) {
    CheckpointTensor t;
    t.name = r.str("tensor name");
    t.value = r.vec<float>("tensor values");
    t.momentum = r.vec<float>("momentum");
    if (!t.momentum.empty() && t.momentum.size() != t.value.size())
      fail(name, "tensor '" + t.name + "' has a momentum buffer of the wrong size");
    for (float v : t.value)
      if (!std::isfinite(v)) fail(name, "tensor '" + t.name + "' holds non-finite values");
    c.tensors.push_back(std::move(t));
  }
  if (r.pos != r.end) fail(name, "checkpoint has trailing bytes");
  if (c.step < 0 || c.total_steps < 0 || c.step > c.total_steps) fail(name, "checkpoint step is out of range");
  return c;
}

void write_checkpoint(const std::string& path, const Checkpoint& c) {
  write_file_atomic(path, serialize_checkpoint(c));
}

Checkpoint read_checkpoint(const std::string& path) {
  const std::string s = read_file(path);
  return parse_checkpoint(path, std::vector<uint8_t>(s.begin(), s.end()));
}

}  // namespace ssc::train
