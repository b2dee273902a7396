// PyTorch .pt state_dict files (torch >= 1.6 zip format): a whitelisting
// unpickler that executes nothing. It understands the opcodes torch.save emits
// (protocol 2, and the protocol 3-4 additions), builds plain values, and knows
// the meaning of exactly these globals:
//   collections.OrderedDict, torch._utils._rebuild_tensor_v2,
//   torch._utils._rebuild_parameter(_with_state), torch.<Dtype>Storage.
// Any other global is refused by name before anything is built.
#include <algorithm>
#include <cstring>
#include <deque>
#include <limits>
#include <map>
#include <optional>
#include <set>

#include "checkpoint_common.h"
#include "checkpoint_zip.h"
#include "ssc/formats/checkpoint.h"
#include "ssc/formats/error.h"

namespace ssc {
namespace {

enum class Kind { none, boolean, integer, floating, string, bytes, tuple, list, dict, global, storage, tensor };

struct Value {
  Kind kind = Kind::none;
  int64_t i = 0;
  double f = 0.0;
  std::string s;                                  // string, bytes, global "module.name", storage key
  std::vector<Value*> items;                      // tuple, list
  std::vector<std::pair<Value*, Value*>> entries;  // dict, in insertion order
  // storage
  DType dtype = DType::f32;
  int64_t numel = 0;
  // tensor
  Value* storage = nullptr;
  int64_t offset = 0;
  std::vector<int64_t> size, stride;
};

const std::map<std::string, DType>& storage_types() {
  static const std::map<std::string, DType> m = {
      {"torch.FloatStorage", DType::f32},   {"torch.HalfStorage", DType::f16},  {"torch.BFloat16Storage", DType::bf16},
      {"torch.DoubleStorage", DType::f64},  {"torch.LongStorage", DType::i64},  {"torch.IntStorage", DType::i32},
      {"torch.ShortStorage", DType::i16},   {"torch.CharStorage", DType::i8},   {"torch.ByteStorage", DType::u8},
      {"torch.BoolStorage", DType::boolean}};
  return m;
}

bool allowed_global(const std::string& name) {
  static const std::set<std::string> callables = {"collections.OrderedDict", "torch._utils._rebuild_tensor_v2",
                                                  "torch._utils._rebuild_parameter",
                                                  "torch._utils._rebuild_parameter_with_state"};
  return callables.count(name) || storage_types().count(name);
}

const char* kind_name(Kind k) {
  switch (k) {
    case Kind::none: return "None";
    case Kind::boolean: return "bool";
    case Kind::integer: return "int";
    case Kind::floating: return "float";
    case Kind::string: return "str";
    case Kind::bytes: return "bytes";
    case Kind::tuple: return "tuple";
    case Kind::list: return "list";
    case Kind::dict: return "dict";
    case Kind::global: return "global";
    case Kind::storage: return "storage";
    case Kind::tensor: return "tensor";
  }
  return "?";
}

class Unpickler {
 public:
  Unpickler(const std::string& file, std::string_view data) : file_(file), d_(data) {}

  Value* run() {
    while (true) {
      if (pos_ >= d_.size()) bad("pickle ends without a STOP opcode (truncated?)");
      const size_t at = pos_;
      const uint8_t op = u8();
      switch (op) {
        case 0x80: {  // PROTO
          const uint8_t v = u8();
          if (v > 5) bad("pickle protocol " + std::to_string(v) + " is not supported");
          break;
        }
        case 0x95: take(8); break;  // FRAME: framing is transparent
        case '.': {                 // STOP
          if (stack_.size() != 1 || !marks_.empty()) bad("pickle stops with an unbalanced stack");
          return stack_.back();
        }
        case '(': marks_.push_back(stack_.size()); break;  // MARK
        case '0': pop(); break;                            // POP
        case '1': pop_mark(); break;                       // POP_MARK
        case '2': push(top());  break;                     // DUP
        case 'N': push(make(Kind::none)); break;
        case 0x88: push(make_bool(true)); break;   // NEWTRUE
        case 0x89: push(make_bool(false)); break;  // NEWFALSE
        case 'J': push(make_int(static_cast<int32_t>(le<uint32_t>(4)))); break;  // BININT
        case 'K': push(make_int(u8())); break;                                // BININT1
        case 'M': push(make_int(le<uint16_t>(2))); break;                     // BININT2
        case 0x8a: {                                                          // LONG1
          const uint8_t n = u8();
          if (n > 8) bad("integer of " + std::to_string(n) + " bytes is too large");
          const std::string_view b = take(n);
          uint64_t v = 0;
          for (size_t k = 0; k < n; ++k) v |= uint64_t(static_cast<uint8_t>(b[k])) << (8 * k);
          if (n > 0 && n < 8 && (static_cast<uint8_t>(b[n - 1]) & 0x80)) v |= ~uint64_t(0) << (8 * n);  // sign-extend
          push(make_int(static_cast<int64_t>(v)));
          break;
        }
        case 'G': {  // BINFLOAT, big-endian
          const std::string_view b = take(8);
          uint64_t v = 0;
          for (size_t k = 0; k < 8; ++k) v = v << 8 | static_cast<uint8_t>(b[k]);
          Value* x = make(Kind::floating);
          std::memcpy(&x->f, &v, 8);
          push(x);
          break;
        }
        case 'X': push(make_str(Kind::string, take(le<uint32_t>(4)))); break;  // BINUNICODE
        case 0x8c: push(make_str(Kind::string, take(u8()))); break;            // SHORT_BINUNICODE
        case 0x8d: push(make_str(Kind::string, take(len64()))); break;         // BINUNICODE8
        case 'T': push(make_str(Kind::string, take(le<uint32_t>(4)))); break;  // BINSTRING
        case 'U': push(make_str(Kind::string, take(u8()))); break;             // SHORT_BINSTRING
        case 'B': push(make_str(Kind::bytes, take(le<uint32_t>(4)))); break;   // BINBYTES
        case 'C': push(make_str(Kind::bytes, take(u8()))); break;              // SHORT_BINBYTES
        case 0x8e: push(make_str(Kind::bytes, take(len64()))); break;          // BINBYTES8
        case ')': push(make(Kind::tuple)); break;                              // EMPTY_TUPLE
        case ']': push(make(Kind::list)); break;                               // EMPTY_LIST
        case '}': push(make(Kind::dict)); break;                               // EMPTY_DICT
        case 't': {                                                            // TUPLE
          Value* t = make(Kind::tuple);
          t->items = pop_mark();
          push(t);
          break;
        }
        case 0x85: case 0x86: case 0x87: {  // TUPLE1..3
          const size_t n = op - 0x84u;
          if (stack_.size() < n + base()) bad("stack underflow in TUPLE" + std::to_string(n));
          Value* t = make(Kind::tuple);
          t->items.assign(stack_.end() - static_cast<long>(n), stack_.end());
          stack_.resize(stack_.size() - n);
          push(t);
          break;
        }
        case 'l': {  // LIST
          Value* l = make(Kind::list);
          l->items = pop_mark();
          push(l);
          break;
        }
        case 'd': {  // DICT
          Value* dct = make(Kind::dict);
          set_items(dct, pop_mark());
          push(dct);
          break;
        }
        case 'a': {  // APPEND
          Value* v = pop();
          Value* l = top();
          if (l->kind != Kind::list) bad("APPEND to a " + std::string(kind_name(l->kind)));
          l->items.push_back(v);
          break;
        }
        case 'e': {  // APPENDS
          std::vector<Value*> vs = pop_mark();
          Value* l = top();
          if (l->kind != Kind::list) bad("APPENDS to a " + std::string(kind_name(l->kind)));
          l->items.insert(l->items.end(), vs.begin(), vs.end());
          break;
        }
        case 's': {  // SETITEM
          Value* v = pop();
          Value* k = pop();
          Value* dct = top();
          set_items(dct, {k, v});
          break;
        }
        case 'u': {  // SETITEMS
          std::vector<Value*> kv = pop_mark();
          set_items(top(), kv);
          break;
        }
        case 'q': memo_put(u8()); break;                // BINPUT
        case 'r': memo_put(le<uint32_t>(4)); break;     // LONG_BINPUT
        case 0x94: memo_put(memo_.size()); break;       // MEMOIZE
        case 'h': push(memo_get(u8())); break;          // BINGET
        case 'j': push(memo_get(le<uint32_t>(4))); break;  // LONG_BINGET
        case 'c': {                                        // GLOBAL "module\nname\n"
          const std::string module = line(), name = line();
          push(make_global(module + "." + name));
          break;
        }
        case 0x93: {  // STACK_GLOBAL
          Value* name = pop();
          Value* module = pop();
          if (name->kind != Kind::string || module->kind != Kind::string) bad("STACK_GLOBAL needs two strings");
          push(make_global(module->s + "." + name->s));
          break;
        }
        case 'Q': {  // BINPERSID
          push(persistent_load(pop()));
          break;
        }
        case 'R': {  // REDUCE
          Value* args = pop();
          Value* fn = pop();
          push(reduce(fn, args));
          break;
        }
        case 'b': {  // BUILD: only attribute state of an OrderedDict (torch's `_metadata`) is expected
          pop();
          Value* obj = top();
          if (obj->kind != Kind::dict && obj->kind != Kind::tensor)
            bad("BUILD on a " + std::string(kind_name(obj->kind)) + " is not supported");
          break;
        }
        default: {
          char buf[64];
          std::snprintf(buf, sizeof buf, "unsupported pickle opcode 0x%02x at offset %zu", op, at);
          bad(buf);
        }
      }
    }
  }

  const std::map<std::string, Value*>& storages() const { return storages_; }

 private:
  [[noreturn]] void bad(const std::string& what) const { fail(file_, what); }

  uint8_t u8() {
    if (pos_ >= d_.size()) bad("pickle is truncated");
    return static_cast<uint8_t>(d_[pos_++]);
  }
  template <class T>
  T le(size_t n) {
    const std::string_view b = take(n);
    T v{};
    std::memcpy(&v, b.data(), n);
    return v;
  }
  size_t len64() {
    const uint64_t n = le<uint64_t>(8);
    if (n > d_.size()) bad("pickle string length " + std::to_string(n) + " runs past its end");
    return static_cast<size_t>(n);
  }
  std::string_view take(size_t n) {
    if (n > d_.size() - pos_) bad("pickle is truncated (a " + std::to_string(n) + "-byte field runs past its end)");
    const std::string_view v = d_.substr(pos_, n);
    pos_ += n;
    return v;
  }
  std::string line() {
    const size_t nl = d_.find('\n', pos_);
    if (nl == std::string_view::npos || nl - pos_ > 256) bad("pickle GLOBAL name is unterminated or too long");
    std::string s(d_.substr(pos_, nl - pos_));
    pos_ = nl + 1;
    return s;
  }

  Value* make(Kind k) {
    if (arena_.size() >= d_.size() + 16) bad("pickle builds more objects than it has bytes");
    arena_.emplace_back();
    arena_.back().kind = k;
    return &arena_.back();
  }
  Value* make_bool(bool b) {
    Value* v = make(Kind::boolean);
    v->i = b;
    return v;
  }
  Value* make_int(int64_t i) {
    Value* v = make(Kind::integer);
    v->i = i;
    return v;
  }
  Value* make_str(Kind k, std::string_view s) {
    Value* v = make(k);
    v->s.assign(s);
    return v;
  }
  Value* make_global(const std::string& name) {
    if (!allowed_global(name)) bad("pickle names global '" + name + "', which is not allowed");
    Value* v = make(Kind::global);
    v->s = name;
    return v;
  }

  size_t base() const { return marks_.empty() ? 0 : marks_.back(); }
  void push(Value* v) {
    if (stack_.size() > (1u << 22)) bad("pickle stack is too deep");
    stack_.push_back(v);
  }
  Value* pop() {
    if (stack_.size() <= base()) bad("pickle stack underflow");
    Value* v = stack_.back();
    stack_.pop_back();
    return v;
  }
  Value* top() {
    if (stack_.size() <= base()) bad("pickle stack underflow");
    return stack_.back();
  }
  std::vector<Value*> pop_mark() {
    if (marks_.empty()) bad("pickle uses a MARK that was never set");
    const size_t m = marks_.back();
    marks_.pop_back();
    std::vector<Value*> v(stack_.begin() + static_cast<long>(m), stack_.end());
    stack_.resize(m);
    return v;
  }
  void set_items(Value* dct, const std::vector<Value*>& kv) {
    if (dct->kind != Kind::dict) bad("SETITEM on a " + std::string(kind_name(dct->kind)));
    if (kv.size() % 2) bad("SETITEMS with an odd number of values");
    for (size_t k = 0; k < kv.size(); k += 2) {
      Value* key = kv[k];
      auto same = [&](const std::pair<Value*, Value*>& e) {
        return e.first->kind == key->kind && e.first->s == key->s && e.first->i == key->i;
      };
      auto it = std::find_if(dct->entries.begin(), dct->entries.end(), same);
      if (it != dct->entries.end()) it->second = kv[k + 1];
      else dct->entries.emplace_back(key, kv[k + 1]);
    }
  }
  void memo_put(size_t idx) {
    if (idx > (1u << 24)) bad("pickle memo index " + std::to_string(idx) + " is too large");
    if (memo_.size() <= idx) memo_.resize(idx + 1, nullptr);
    memo_[idx] = top();
  }
  Value* memo_get(size_t idx) {
    if (idx >= memo_.size() || !memo_[idx]) bad("pickle reads memo slot " + std::to_string(idx) + ", which was never set");
    return memo_[idx];
  }

  // ('storage', torch.XStorage, key, location, numel); the same key is the same storage.
  Value* persistent_load(Value* pid) {
    if (pid->kind != Kind::tuple || pid->items.size() != 5 || pid->items[0]->kind != Kind::string ||
        pid->items[0]->s != "storage")
      bad("pickle persistent id is not a ('storage', type, key, location, numel) tuple");
    Value* type = pid->items[1];
    Value* key = pid->items[2];
    Value* numel = pid->items[4];
    if (type->kind != Kind::global || !storage_types().count(type->s)) bad("persistent id names no storage type");
    if (key->kind != Kind::string || key->s.empty() || key->s.size() > 64) bad("persistent id has a bad storage key");
    if (numel->kind != Kind::integer || numel->i < 0) bad("storage '" + key->s + "' has a bad element count");
    auto it = storages_.find(key->s);
    if (it != storages_.end()) {
      if (it->second->dtype != storage_types().at(type->s) || it->second->numel != numel->i)
        bad("storage '" + key->s + "' is described twice with different types or sizes");
      return it->second;
    }
    Value* s = make(Kind::storage);
    s->s = key->s;
    s->dtype = storage_types().at(type->s);
    s->numel = numel->i;
    storages_[key->s] = s;
    return s;
  }

  std::vector<int64_t> int_tuple(Value* v, const char* what) {
    if (v->kind != Kind::tuple) bad(std::string("tensor ") + what + " is not a tuple");
    if (v->items.size() > detail::kMaxCheckpointRank) bad(std::string("tensor ") + what + " has too many dimensions");
    std::vector<int64_t> out;
    for (Value* x : v->items) {
      if (x->kind != Kind::integer) bad(std::string("tensor ") + what + " holds a non-integer");
      out.push_back(x->i);
    }
    return out;
  }

  Value* reduce(Value* fn, Value* args) {
    if (fn->kind != Kind::global) bad("pickle calls a " + std::string(kind_name(fn->kind)) + ", not an allowed global");
    if (args->kind != Kind::tuple) bad("pickle calls '" + fn->s + "' without an argument tuple");
    const auto& a = args->items;
    if (fn->s == "collections.OrderedDict") {
      if (!a.empty()) bad("OrderedDict with arguments is not supported");
      return make(Kind::dict);
    }
    if (fn->s == "torch._utils._rebuild_tensor_v2") {
      if (a.size() < 6 || a.size() > 7 || a[0]->kind != Kind::storage || a[1]->kind != Kind::integer)
        bad("_rebuild_tensor_v2 has unexpected arguments");
      Value* t = make(Kind::tensor);
      t->storage = a[0];
      t->offset = a[1]->i;
      t->size = int_tuple(a[2], "size");
      t->stride = int_tuple(a[3], "stride");
      if (t->size.size() != t->stride.size()) bad("tensor size and stride have different lengths");
      return t;
    }
    if (fn->s == "torch._utils._rebuild_parameter" || fn->s == "torch._utils._rebuild_parameter_with_state") {
      if (a.empty() || a[0]->kind != Kind::tensor) bad(fn->s + " has unexpected arguments");
      return a[0];
    }
    bad("pickle calls '" + fn->s + "', which is not callable here");
  }

  const std::string& file_;
  std::string_view d_;
  size_t pos_ = 0;
  std::deque<Value> arena_;
  std::vector<Value*> stack_, memo_;
  std::vector<size_t> marks_;
  std::map<std::string, Value*> storages_;
};

bool ends_with(const std::string& s, std::string_view suffix) {
  return s.size() >= suffix.size() && s.compare(s.size() - suffix.size(), suffix.size(), suffix) == 0;
}

constexpr unsigned char kLegacyMagic[] = {0x80, 0x02, 0x8a, 0x0a, 0x6c, 0xfc, 0x9c, 0x46, 0xf9, 0x20, 0x6a, 0xa8, 0x50, 0x19};
constexpr const char* kResave = "re-save it from a current torch with torch.save(model.state_dict(), path)";

}  // namespace

WeightMap read_pytorch_checkpoint(const std::string& path) {
  const std::string bytes = read_file(path);
  if (!detail::looks_like_zip(bytes)) {
    if (bytes.size() >= sizeof kLegacyMagic && std::memcmp(bytes.data(), kLegacyMagic, sizeof kLegacyMagic) == 0)
      fail(path, std::string("is a legacy (pre-1.6) PyTorch file, which is not supported; ") + kResave);
    if (!bytes.empty() && static_cast<uint8_t>(bytes[0]) == 0x80)
      fail(path, std::string("is a bare pickle, not a PyTorch zip checkpoint; ") + kResave);
    fail(path, "is not a PyTorch checkpoint (not a zip archive)");
  }
  detail::ZipArchive zip(path, bytes);
  const detail::ZipArchive::Entry* pkl = nullptr;
  for (const auto& e : zip.entries()) {
    if (ends_with(e.name, "/constants.pkl") || e.name == "constants.pkl" || e.name.find("/code/") != std::string::npos)
      fail(path, std::string("is a TorchScript archive (torch.jit.save), not a state_dict; load it in Python and ") +
                     kResave);
    if (e.name == "data.pkl" || ends_with(e.name, "/data.pkl")) {
      if (pkl) fail(path, "zip holds more than one data.pkl");
      pkl = &e;
    }
  }
  if (!pkl) fail(path, "zip holds no data.pkl, so it is not a PyTorch checkpoint");
  const std::string prefix = pkl->name.substr(0, pkl->name.size() - std::string("data.pkl").size());
  if (const auto* bo = zip.find(prefix + "byteorder")) {
    const std::string order = zip.read(*bo);
    if (order != "little") fail(path, "stores tensors in '" + order + "' byte order; only little-endian is supported");
  }

  const std::string pickle = zip.read(*pkl);
  Unpickler u(path, pickle);
  const Value* root = u.run();
  if (root->kind != Kind::dict) fail(path, std::string("holds a pickled ") + kind_name(root->kind) + ", not a state_dict");
  // A bare state_dict, or a training checkpoint {"state_dict": {...}, ...} / {"model": {...}, ...}.
  const Value* sd = root;
  const bool all_tensors = std::all_of(root->entries.begin(), root->entries.end(),
                                       [](const auto& e) { return e.second->kind == Kind::tensor; });
  if (!all_tensors) {
    for (const char* key : {"state_dict", "model", "model_state_dict"})
      for (const auto& [k, v] : root->entries)
        if (k->kind == Kind::string && k->s == key && v->kind == Kind::dict && sd == root) sd = v;
  }

  // Storage bytes, read once per key (shared storages are shared here too).
  std::map<std::string, std::string> storage_bytes;
  WeightMap out;
  for (const auto& [k, v] : sd->entries) {
    if (k->kind != Kind::string) fail(path, std::string("state_dict has a ") + kind_name(k->kind) + " key");
    const std::string& name = k->s;
    if (v->kind != Kind::tensor)
      fail(path, "state_dict entry '" + name + "' is a " + kind_name(v->kind) + ", not a tensor");
    const Value* st = v->storage;
    auto it = storage_bytes.find(st->s);
    if (it == storage_bytes.end()) {
      const auto* member = zip.find(prefix + "data/" + st->s);
      if (!member) fail(path, "tensor '" + name + "' refers to storage '" + st->s + "', which is missing from the zip");
      it = storage_bytes.emplace(st->s, zip.read(*member)).first;
    }
    const size_t esize = dtype_size(st->dtype);
    if (it->second.size() / esize < static_cast<uint64_t>(st->numel))
      fail(path, "storage '" + st->s + "' has " + std::to_string(it->second.size()) + " bytes, less than its " +
                     std::to_string(st->numel) + " elements");
    // Every element the view reaches must lie inside the storage.
    const int64_t numel = detail::checked_element_count(path, name, v->size, st->numel);
    if (v->offset < 0) fail(path, "tensor '" + name + "' has a negative storage offset");
    if (numel > 0) {
      int64_t last = v->offset;
      for (size_t a = 0; a < v->size.size(); ++a) {
        if (v->stride[a] < 0 || v->stride[a] > st->numel) fail(path, "tensor '" + name + "' has an invalid stride");
        last += (v->size[a] - 1) * v->stride[a];
      }
      if (v->offset >= st->numel || last >= st->numel)
        fail(path, "tensor '" + name + "' reaches element " + std::to_string(last) + " of a storage of " +
                       std::to_string(st->numel));
    }
    detail::add_weight(out, path, name, st->dtype, v->size, reinterpret_cast<const uint8_t*>(it->second.data()),
                       v->offset, v->stride);
  }
  if (out.empty()) fail(path, "holds no floating-point tensors");
  return out;
}

}  // namespace ssc
