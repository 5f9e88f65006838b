#pragma once
// A small JSON reader and writer for configuration, rig, sequence and report
// files. Parsing works on text (core opens no files); errors name the source,
// the line and column, and the reason:  "rig.json:line 12 col 7: expected ','".
// Every value remembers its line, so callers can report semantic errors at the
// right place (json_error(value, source, reason)).
//
//   auto doc = parse_json(text, "paper_rig.json");
//   if (!doc) return doc.error();
//   const JsonValue* cams = doc->find("cameras");
//   for (const JsonValue& c : cams->array()) c.find("width")->number();
//
//   JsonValue out = JsonValue::new_object();
//   out.set("f1", 0.98);  out.set("name", "linear_walk");
//   std::string text = format_json(out);   // pretty, 2-space indent

#include <cstdint>
#include <string>
#include <string_view>
#include <utility>
#include <vector>

#include "hullcap/core/result.hpp"

namespace hullcap {

class JsonValue {
 public:
  enum class Type : std::uint8_t { kNull, kBool, kNumber, kString, kArray, kObject };

  JsonValue() = default;
  JsonValue(std::nullptr_t) {}                                       // NOLINT
  JsonValue(bool b) : type_(Type::kBool), bool_(b) {}                // NOLINT
  JsonValue(double d) : type_(Type::kNumber), number_(d) {}          // NOLINT
  JsonValue(int i) : type_(Type::kNumber), number_(i) {}             // NOLINT
  JsonValue(long i) : type_(Type::kNumber), number_(static_cast<double>(i)) {}        // NOLINT
  JsonValue(long long i) : type_(Type::kNumber), number_(static_cast<double>(i)) {}   // NOLINT
  JsonValue(unsigned i) : type_(Type::kNumber), number_(i) {}        // NOLINT
  JsonValue(unsigned long i) : type_(Type::kNumber), number_(static_cast<double>(i)) {}  // NOLINT
  JsonValue(std::string s) : type_(Type::kString), string_(std::move(s)) {}  // NOLINT
  JsonValue(const char* s) : type_(Type::kString), string_(s) {}     // NOLINT
  JsonValue(std::string_view s) : type_(Type::kString), string_(s) {}  // NOLINT
  static JsonValue new_array() { JsonValue v; v.type_ = Type::kArray; return v; }
  static JsonValue new_object() { JsonValue v; v.type_ = Type::kObject; return v; }

  Type type() const { return type_; }
  bool is_null() const { return type_ == Type::kNull; }
  bool is_bool() const { return type_ == Type::kBool; }
  bool is_number() const { return type_ == Type::kNumber; }
  bool is_string() const { return type_ == Type::kString; }
  bool is_array() const { return type_ == Type::kArray; }
  bool is_object() const { return type_ == Type::kObject; }
  static const char* type_name(Type t);

  // Accessors: the value of the asked type, or a neutral default (false, 0,
  // "", empty) when the type differs: check the type first where it matters.
  bool boolean() const { return type_ == Type::kBool && bool_; }
  double number() const { return type_ == Type::kNumber ? number_ : 0.0; }
  const std::string& string() const { return string_; }
  const std::vector<JsonValue>& array_items() const { return items_; }
  const std::vector<JsonValue>& array() const { return items_; }
  const std::vector<std::pair<std::string, JsonValue>>& members() const { return members_; }
  std::size_t size() const { return type_ == Type::kObject ? members_.size() : items_.size(); }

  // Object member by key (nullptr when absent or not an object).
  const JsonValue* find(std::string_view key) const;
  JsonValue* find(std::string_view key);

  // Building: set a member (replacing one of the same key; returns the
  // member) / append an item (returns *this, so pushes chain).
  JsonValue& set(std::string key, JsonValue value);
  JsonValue& push(JsonValue value);

  int line() const { return line_; }
  int column() const { return column_; }

 private:
  friend class JsonParser;
  Type type_ = Type::kNull;
  bool bool_ = false;
  double number_ = 0.0;
  std::string string_;
  std::vector<JsonValue> items_;
  std::vector<std::pair<std::string, JsonValue>> members_;
  int line_ = 0;
  int column_ = 0;
};

// Parses one JSON document (RFC 8259; nesting limited to 64 levels; no
// trailing garbage).
Result<JsonValue> parse_json(std::string_view text, std::string_view source);

// Pretty-prints with `indent` spaces (0: one line). Numbers use the shortest
// text that reads back to the same double; NaN and infinities become null.
std::string format_json(const JsonValue& value, int indent = 2);

// An Error at a value's place: "source:line L: reason".
Error json_error(const JsonValue& at, std::string_view source, std::string reason);

// Helpers for readers: a required member of the given type, else an Error
// naming the key and what was expected.
Result<const JsonValue*> json_member(const JsonValue& object, std::string_view key, JsonValue::Type type,
                                     std::string_view source);
Result<double> json_number(const JsonValue& object, std::string_view key, std::string_view source, double min,
                           double max);

}  // namespace hullcap
