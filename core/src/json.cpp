#include "hullcap/core/json.hpp"

#include <charconv>
#include <cmath>
#include <cstdio>

namespace hullcap {

const char* JsonValue::type_name(Type t) {
  switch (t) {
    case Type::kNull: return "null";
    case Type::kBool: return "a boolean";
    case Type::kNumber: return "a number";
    case Type::kString: return "a string";
    case Type::kArray: return "an array";
    case Type::kObject: return "an object";
  }
  return "?";
}

const JsonValue* JsonValue::find(std::string_view key) const {
  if (type_ != Type::kObject) return nullptr;
  for (const auto& [k, v] : members_)
    if (k == key) return &v;
  return nullptr;
}

JsonValue* JsonValue::find(std::string_view key) {
  return const_cast<JsonValue*>(static_cast<const JsonValue*>(this)->find(key));
}

JsonValue& JsonValue::set(std::string key, JsonValue value) {
  if (type_ != Type::kObject) *this = new_object();
  for (auto& [k, v] : members_)
    if (k == key) return v = std::move(value);
  members_.emplace_back(std::move(key), std::move(value));
  return members_.back().second;
}

JsonValue& JsonValue::push(JsonValue value) {
  if (type_ != Type::kArray) *this = new_array();
  items_.push_back(std::move(value));
  return *this;
}

class JsonParser {
 public:
  JsonParser(std::string_view text, std::string_view source) : text_(text), source_(source) {}

  Result<JsonValue> parse() {
    JsonValue v;
    skip_space();
    if (!value(v, 0)) return error_;
    skip_space();
    if (pos_ < text_.size()) return fail("unexpected text after the JSON value");
    return v;
  }

 private:
  std::string_view text_;
  std::string_view source_;
  std::size_t pos_ = 0;
  int line_ = 1;
  std::size_t line_start_ = 0;
  Error error_;

  int column() const { return static_cast<int>(pos_ - line_start_) + 1; }

  Error fail(const std::string& reason) {
    error_ = make_error(std::string(source_), "line " + std::to_string(line_) + " col " + std::to_string(column()),
                        reason);
    return error_;
  }

  void skip_space() {
    while (pos_ < text_.size()) {
      char c = text_[pos_];
      if (c == '\n') {
        ++line_;
        line_start_ = pos_ + 1;
      } else if (c != ' ' && c != '\t' && c != '\r') {
        break;
      }
      ++pos_;
    }
  }

  bool literal(std::string_view word) {
    if (text_.substr(pos_, word.size()) != word) return false;
    pos_ += word.size();
    return true;
  }

  bool value(JsonValue& out, int depth) {
    if (depth > 64) {
      fail("nesting deeper than 64 levels");
      return false;
    }
    if (pos_ >= text_.size()) {
      fail("unexpected end of text, expected a value");
      return false;
    }
    out.line_ = line_;
    out.column_ = column();
    char c = text_[pos_];
    if (c == '{') return object(out, depth);
    if (c == '[') return array(out, depth);
    if (c == '"') {
      out.type_ = JsonValue::Type::kString;
      return string(out.string_);
    }
    if (c == '-' || (c >= '0' && c <= '9')) return number(out);
    if (literal("true")) {
      out.type_ = JsonValue::Type::kBool;
      out.bool_ = true;
      return true;
    }
    if (literal("false")) {
      out.type_ = JsonValue::Type::kBool;
      out.bool_ = false;
      return true;
    }
    if (literal("null")) {
      out.type_ = JsonValue::Type::kNull;
      return true;
    }
    if (static_cast<unsigned char>(c) < 0x20 || static_cast<unsigned char>(c) >= 0x7f)
      fail("unexpected byte 0x" + hex(static_cast<unsigned char>(c)) + ", expected a value");
    else
      fail(std::string("unexpected '") + c + "', expected a value");
    return false;
  }

  static std::string hex(unsigned v) {
    char buf[8];
    std::snprintf(buf, sizeof buf, "%02x", v);
    return buf;
  }

  bool number(JsonValue& out) {
    std::size_t start = pos_;
    if (text_[pos_] == '-') ++pos_;
    auto digits = [&] {
      std::size_t s = pos_;
      while (pos_ < text_.size() && text_[pos_] >= '0' && text_[pos_] <= '9') ++pos_;
      return pos_ - s;
    };
    std::size_t int_digits = digits();
    if (int_digits == 0) {
      fail("a number needs digits");
      return false;
    }
    if (int_digits > 1 && text_[start + (text_[start] == '-' ? 1 : 0)] == '0') {
      fail("a number may not start with 0");
      return false;
    }
    if (pos_ < text_.size() && text_[pos_] == '.') {
      ++pos_;
      if (digits() == 0) {
        fail("digits expected after '.'");
        return false;
      }
    }
    if (pos_ < text_.size() && (text_[pos_] == 'e' || text_[pos_] == 'E')) {
      ++pos_;
      if (pos_ < text_.size() && (text_[pos_] == '+' || text_[pos_] == '-')) ++pos_;
      if (digits() == 0) {
        fail("digits expected in the exponent");
        return false;
      }
    }
    double d = 0;
    auto [ptr, ec] = std::from_chars(text_.data() + start, text_.data() + pos_, d);
    if (ec != std::errc() || !std::isfinite(d)) {
      pos_ = start;
      fail("number out of range");
      return false;
    }
    (void)ptr;
    out.type_ = JsonValue::Type::kNumber;
    out.number_ = d;
    return true;
  }

  static void append_utf8(std::string& s, unsigned cp) {
    if (cp < 0x80) {
      s += static_cast<char>(cp);
    } else if (cp < 0x800) {
      s += static_cast<char>(0xC0 | (cp >> 6));
      s += static_cast<char>(0x80 | (cp & 0x3F));
    } else if (cp < 0x10000) {
      s += static_cast<char>(0xE0 | (cp >> 12));
      s += static_cast<char>(0x80 | ((cp >> 6) & 0x3F));
      s += static_cast<char>(0x80 | (cp & 0x3F));
    } else {
      s += static_cast<char>(0xF0 | (cp >> 18));
      s += static_cast<char>(0x80 | ((cp >> 12) & 0x3F));
      s += static_cast<char>(0x80 | ((cp >> 6) & 0x3F));
      s += static_cast<char>(0x80 | (cp & 0x3F));
    }
  }

  bool hex4(unsigned& cp) {
    if (pos_ + 4 > text_.size()) {
      fail("incomplete \\u escape");
      return false;
    }
    cp = 0;
    for (int i = 0; i < 4; ++i) {
      char h = text_[pos_++];
      cp <<= 4;
      if (h >= '0' && h <= '9') cp |= static_cast<unsigned>(h - '0');
      else if (h >= 'a' && h <= 'f') cp |= static_cast<unsigned>(h - 'a' + 10);
      else if (h >= 'A' && h <= 'F') cp |= static_cast<unsigned>(h - 'A' + 10);
      else {
        --pos_;
        fail("bad hex digit in \\u escape");
        return false;
      }
    }
    return true;
  }

  bool string(std::string& out) {
    ++pos_;  // opening quote
    for (;;) {
      if (pos_ >= text_.size()) {
        fail("unterminated string");
        return false;
      }
      char c = text_[pos_];
      if (c == '"') {
        ++pos_;
        return true;
      }
      if (static_cast<unsigned char>(c) < 0x20) {
        fail(c == '\n' ? "line break inside a string" : "control character inside a string");
        return false;
      }
      if (c == '\\') {
        ++pos_;
        if (pos_ >= text_.size()) {
          fail("unterminated escape");
          return false;
        }
        char e = text_[pos_++];
        switch (e) {
          case '"': out += '"'; break;
          case '\\': out += '\\'; break;
          case '/': out += '/'; break;
          case 'b': out += '\b'; break;
          case 'f': out += '\f'; break;
          case 'n': out += '\n'; break;
          case 'r': out += '\r'; break;
          case 't': out += '\t'; break;
          case 'u': {
            unsigned cp = 0;
            if (!hex4(cp)) return false;
            if (cp >= 0xD800 && cp < 0xDC00) {
              unsigned lo = 0;
              if (text_.substr(pos_, 2) != "\\u") {
                fail("unpaired surrogate in \\u escape");
                return false;
              }
              pos_ += 2;
              if (!hex4(lo) || lo < 0xDC00 || lo > 0xDFFF) {
                fail("unpaired surrogate in \\u escape");
                return false;
              }
              cp = 0x10000 + ((cp - 0xD800) << 10) + (lo - 0xDC00);
            }
            append_utf8(out, cp);
            break;
          }
          default:
            --pos_;
            fail(std::string("unknown escape \\") + e);
            return false;
        }
        continue;
      }
      out += c;
      ++pos_;
    }
  }

  bool array(JsonValue& out, int depth) {
    out.type_ = JsonValue::Type::kArray;
    ++pos_;
    skip_space();
    if (pos_ < text_.size() && text_[pos_] == ']') {
      ++pos_;
      return true;
    }
    for (;;) {
      JsonValue item;
      skip_space();
      if (!value(item, depth + 1)) return false;
      out.items_.push_back(std::move(item));
      skip_space();
      if (pos_ >= text_.size()) {
        fail("unterminated array, expected ',' or ']'");
        return false;
      }
      if (text_[pos_] == ',') {
        ++pos_;
        continue;
      }
      if (text_[pos_] == ']') {
        ++pos_;
        return true;
      }
      fail(std::string("expected ',' or ']' in an array, found '") + text_[pos_] + "'");
      return false;
    }
  }

  bool object(JsonValue& out, int depth) {
    out.type_ = JsonValue::Type::kObject;
    ++pos_;
    skip_space();
    if (pos_ < text_.size() && text_[pos_] == '}') {
      ++pos_;
      return true;
    }
    for (;;) {
      skip_space();
      if (pos_ >= text_.size() || text_[pos_] != '"') {
        fail("expected a quoted key in an object");
        return false;
      }
      std::string key;
      if (!string(key)) return false;
      for (const auto& m : out.members_)
        if (m.first == key) {
          fail("duplicate key \"" + key + "\"");
          return false;
        }
      skip_space();
      if (pos_ >= text_.size() || text_[pos_] != ':') {
        fail("expected ':' after key \"" + key + "\"");
        return false;
      }
      ++pos_;
      skip_space();
      JsonValue v;
      if (!value(v, depth + 1)) return false;
      out.members_.emplace_back(std::move(key), std::move(v));
      skip_space();
      if (pos_ >= text_.size()) {
        fail("unterminated object, expected ',' or '}'");
        return false;
      }
      if (text_[pos_] == ',') {
        ++pos_;
        continue;
      }
      if (text_[pos_] == '}') {
        ++pos_;
        return true;
      }
      fail(std::string("expected ',' or '}' in an object, found '") + text_[pos_] + "'");
      return false;
    }
  }
};

Result<JsonValue> parse_json(std::string_view text, std::string_view source) {
  return JsonParser(text, source).parse();
}

namespace {

void format_string(std::string& out, const std::string& s) {
  out += '"';
  for (unsigned char c : s) {
    switch (c) {
      case '"': out += "\\\""; break;
      case '\\': out += "\\\\"; break;
      case '\n': out += "\\n"; break;
      case '\r': out += "\\r"; break;
      case '\t': out += "\\t"; break;
      default:
        if (c < 0x20) {
          char buf[8];
          std::snprintf(buf, sizeof buf, "\\u%04x", c);
          out += buf;
        } else {
          out += static_cast<char>(c);
        }
    }
  }
  out += '"';
}

void format_number(std::string& out, double d) {
  if (!std::isfinite(d)) {
    out += "null";
    return;
  }
  if (d == 0) {
    out += "0";
    return;
  }
  char buf[64];
  auto [ptr, ec] = std::to_chars(buf, buf + sizeof buf, d);
  if (ec != std::errc()) {
    out += "null";
    return;
  }
  out.append(buf, ptr);
}

void format_value(std::string& out, const JsonValue& v, int indent, int level) {
  auto newline = [&](int lvl) {
    if (indent <= 0) return;
    out += '\n';
    out.append(static_cast<std::size_t>(indent * lvl), ' ');
  };
  switch (v.type()) {
    case JsonValue::Type::kNull: out += "null"; break;
    case JsonValue::Type::kBool: out += v.boolean() ? "true" : "false"; break;
    case JsonValue::Type::kNumber: format_number(out, v.number()); break;
    case JsonValue::Type::kString: format_string(out, v.string()); break;
    case JsonValue::Type::kArray: {
      if (v.array().empty()) {
        out += "[]";
        break;
      }
      // Arrays of plain numbers stay on one line (vectors, matrices' rows).
      bool flat = true;
      for (const auto& i : v.array())
        if (i.is_array() || i.is_object()) flat = false;
      out += '[';
      bool first = true;
      for (const auto& i : v.array()) {
        if (!first) out += flat ? ", " : ",";
        first = false;
        if (!flat) newline(level + 1);
        format_value(out, i, indent, level + 1);
      }
      if (!flat) newline(level);
      out += ']';
      break;
    }
    case JsonValue::Type::kObject: {
      if (v.members().empty()) {
        out += "{}";
        break;
      }
      out += '{';
      bool first = true;
      for (const auto& [k, m] : v.members()) {
        if (!first) out += ',';
        first = false;
        newline(level + 1);
        format_string(out, k);
        out += indent > 0 ? ": " : ":";
        format_value(out, m, indent, level + 1);
      }
      newline(level);
      out += '}';
      break;
    }
  }
}

}  // namespace

std::string format_json(const JsonValue& value, int indent) {
  std::string out;
  format_value(out, value, indent, 0);
  if (indent > 0) out += '\n';
  return out;
}

Error json_error(const JsonValue& at, std::string_view source, std::string reason) {
  return make_error(std::string(source), at.line() > 0 ? "line " + std::to_string(at.line()) : "", std::move(reason));
}

Result<const JsonValue*> json_member(const JsonValue& object, std::string_view key, JsonValue::Type type,
                                     std::string_view source) {
  const JsonValue* m = object.find(key);
  if (!m) return json_error(object, source, "missing key \"" + std::string(key) + "\"");
  if (m->type() != type)
    return json_error(*m, source,
                      "key \"" + std::string(key) + "\" must be " + JsonValue::type_name(type) + ", not " +
                          JsonValue::type_name(m->type()));
  return m;
}

Result<double> json_number(const JsonValue& object, std::string_view key, std::string_view source, double min,
                           double max) {
  auto m = json_member(object, key, JsonValue::Type::kNumber, source);
  if (!m) return m.error();
  double d = (*m)->number();
  if (d < min || d > max) {
    char buf[160];
    std::snprintf(buf, sizeof buf, "key \"%.*s\" = %g is out of range [%g, %g]", static_cast<int>(key.size()),
                  key.data(), d, min, max);
    return json_error(**m, source, buf);
  }
  return d;
}

}  // namespace hullcap
