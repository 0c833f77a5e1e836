#include "io/yaml.h"

#include <gtest/gtest.h>

#include "test_util.h"

namespace vlma {
namespace {

YamlNode Parse(const std::string& text) {
  auto r = ParseYaml(text, "t.yaml");
  EXPECT_TRUE(r.ok()) << r.status().ToString();
  return r.ok() ? *r : YamlNode{};
}

Status ParseError(const std::string& text) { return ParseYaml(text, "t.yaml").status(); }

TEST(Yaml, BlockMappingsScalarsAndLines) {
  const YamlNode root = Parse(
      "%YAML 1.2\n"
      "---\n"
      "# comment\n"
      "name: front camera   # trailing comment\n"
      "width: 640\n"
      "empty:\n"
      "url: http://example.org/a#b\n"
      "time: 12:30:00\n"
      "nested:\n"
      "  a: 1\n"
      "\n"
      "  b:\n"
      "    c: deep\n"
      "last: ~\n");
  ASSERT_TRUE(root.IsMap());
  ASSERT_EQ(root.map.size(), 7u);
  EXPECT_EQ(root.Find("name")->scalar, "front camera");
  EXPECT_EQ(root.Find("name")->line, 4);
  EXPECT_EQ(root.Find("width")->scalar, "640");
  EXPECT_EQ(root.Find("empty")->kind, YamlNode::Kind::kNull);
  EXPECT_EQ(root.Find("empty")->line, 6);
  EXPECT_EQ(root.Find("url")->scalar, "http://example.org/a#b");
  EXPECT_EQ(root.Find("time")->scalar, "12:30:00");
  const YamlNode* nested = root.Find("nested");
  ASSERT_TRUE(nested && nested->IsMap());
  EXPECT_EQ(nested->Find("b")->Find("c")->scalar, "deep");
  EXPECT_EQ(nested->Find("b")->Find("c")->line, 13);
  EXPECT_EQ(root.Find("last")->kind, YamlNode::Kind::kNull);
  EXPECT_EQ(root.map[0].first, "name");  // file order
  EXPECT_EQ(root.Find("missing"), nullptr);
}

TEST(Yaml, QuotedScalars) {
  const YamlNode root = Parse(
      "a: \"x: y # not a comment\"\n"
      "b: 'it''s'\n"
      "c: \"tab\\tquote\\\" backslash\\\\\"\n"
      "\"quoted key\": 1\n"
      "d: \"\"\n");
  EXPECT_EQ(root.Find("a")->scalar, "x: y # not a comment");
  EXPECT_EQ(root.Find("b")->scalar, "it's");
  EXPECT_EQ(root.Find("c")->scalar, "tab\tquote\" backslash\\");
  EXPECT_EQ(root.Find("quoted key")->scalar, "1");
  EXPECT_TRUE(root.Find("d")->IsScalar());
  EXPECT_EQ(root.Find("d")->scalar, "");
}

TEST(Yaml, SequencesBlockAndFlow) {
  const YamlNode root = Parse(
      "flow: [1, 2.5, -3e2, [4, 5]]\n"
      "block:\n"
      "  - a\n"
      "  - [b, c]\n"
      "  -\n"
      "    k: v\n"
      "same_indent:\n"
      "- 1\n"
      "- 2\n"
      "maps:\n"
      "  - name: x\n"
      "    size: 1\n"
      "  - name: y\n"
      "nested:\n"
      "  - - 1\n"
      "    - 2\n"
      "  - - 3\n"
      "empty: []\n"
      "map: {a: 1, b: [x, y], c: {d: e}, f:}\n");
  const YamlNode* flow = root.Find("flow");
  ASSERT_TRUE(flow && flow->IsSequence());
  auto values = flow->AsDoubles("t.yaml", "flow");
  ASSERT_TRUE(values.ok()) << values.status().ToString();
  EXPECT_EQ(*values, (std::vector<double>{1, 2.5, -300, 4, 5}));
  const YamlNode* block = root.Find("block");
  ASSERT_EQ(block->items.size(), 3u);
  EXPECT_EQ(block->items[0].scalar, "a");
  EXPECT_EQ(block->items[1].items[1].scalar, "c");
  EXPECT_EQ(block->items[2].Find("k")->scalar, "v");
  EXPECT_EQ(block->items[2].Find("k")->line, 6);
  EXPECT_EQ(root.Find("same_indent")->items.size(), 2u);
  const YamlNode* maps = root.Find("maps");
  ASSERT_EQ(maps->items.size(), 2u);
  EXPECT_EQ(maps->items[0].Find("size")->scalar, "1");
  EXPECT_EQ(maps->items[1].Find("name")->scalar, "y");
  const YamlNode* nested = root.Find("nested");
  ASSERT_EQ(nested->items.size(), 2u);
  EXPECT_EQ(nested->items[0].items.size(), 2u);
  EXPECT_EQ(nested->items[1].items[0].scalar, "3");
  EXPECT_TRUE(root.Find("empty")->IsSequence());
  EXPECT_TRUE(root.Find("empty")->items.empty());
  const YamlNode* map = root.Find("map");
  ASSERT_TRUE(map->IsMap());
  EXPECT_EQ(map->Find("b")->items[1].scalar, "y");
  EXPECT_EQ(map->Find("c")->Find("d")->scalar, "e");
  EXPECT_EQ(map->Find("f")->kind, YamlNode::Kind::kNull);
}

TEST(Yaml, TagsAndMultiLineFlow) {
  const YamlNode root = Parse(
      "# yaml-cpp: OpenCV's tags, ROS's layout\n"
      "K: !!opencv-matrix\n"
      "   rows: 3\n"
      "   cols: 3\n"
      "   dt: d\n"
      "   data: [ 1., 0., 3.2e+02, 0.,   # first row and a half\n"
      "       1., 2.4e+02,\n"
      "       0., 0., 1. ]\n"
      "D: !!opencv-matrix {rows: 1, cols: 2,\n"
      "  dt: d, data: [0.1, -0.2]}\n"
      "s: !!str 42\n");
  const YamlNode* K = root.Find("K");
  ASSERT_TRUE(K && K->IsMap());
  EXPECT_EQ(K->tag, "!!opencv-matrix");
  auto data = K->Find("data")->AsDoubles("t.yaml", "data");
  ASSERT_TRUE(data.ok()) << data.status().ToString();
  EXPECT_EQ(data->size(), 9u);
  EXPECT_EQ((*data)[2], 320.0);
  EXPECT_EQ(K->Find("data")->line, 6);
  EXPECT_EQ(K->Find("data")->items[6].line, 8);
  const YamlNode* D = root.Find("D");
  EXPECT_EQ(D->tag, "!!opencv-matrix");
  EXPECT_EQ(D->Find("data")->items.size(), 2u);
  EXPECT_EQ(root.Find("s")->tag, "!!str");
  EXPECT_EQ(root.Find("s")->scalar, "42");
}

TEST(Yaml, NumberAccessorsNameSourceLineAndField) {
  const YamlNode root = Parse("a: 1.5\nb: abc\nc: 7\nd: [1, x]\ne: nan\nf: 3000000000\ng: {k: 1}\nh: +2\n");
  EXPECT_EQ(*root.Find("a")->AsDouble("t.yaml", "a"), 1.5);
  EXPECT_EQ(*root.Find("h")->AsDouble("t.yaml", "h"), 2.0);
  EXPECT_EQ(root.Find("b")->AsDouble("t.yaml", "b").status().message(), "t.yaml:2: field 'b': not a number 'abc'");
  EXPECT_EQ(*root.Find("c")->AsInt("t.yaml", "c"), 7);
  EXPECT_NE(root.Find("a")->AsInt("t.yaml", "a").status().message().find("t.yaml:1: field 'a': not an integer"),
            std::string::npos);
  EXPECT_NE(root.Find("f")->AsInt("t.yaml", "f").status().message().find("out of range"), std::string::npos);
  EXPECT_EQ(root.Find("d")->AsDoubles("t.yaml", "d").status().message(), "t.yaml:4: field 'd[1]': not a number 'x'");
  EXPECT_NE(root.Find("e")->AsDouble("t.yaml", "e").status().message().find("not a finite number"), std::string::npos);
  EXPECT_NE(root.Find("g")->AsDouble("t.yaml", "g").status().message().find("got a mapping"), std::string::npos);
  EXPECT_NE(root.Find("a")->AsDoubles("t.yaml", "a").status().message().find("expected a sequence"), std::string::npos);
}

TEST(Yaml, EmptyDocumentIsNull) {
  EXPECT_EQ(Parse("").kind, YamlNode::Kind::kNull);
  EXPECT_EQ(Parse("# nothing\n---\n").kind, YamlNode::Kind::kNull);
  EXPECT_EQ(Parse("%YAML:1.0\n").kind, YamlNode::Kind::kNull);  // cv::FileStorage
  EXPECT_EQ(Parse("just a scalar\n").scalar, "just a scalar");
}

TEST(Yaml, OpenCvFileStorageFilesThroughOpenCv) {
  const YamlNode root = Parse(
      "%YAML:1.0\n"
      "---\n"
      "image_width: 640\n"
      "name: \"front camera\"\n"
      "K: !!opencv-matrix\n"
      "   rows: 3\n"
      "   cols: 3\n"
      "   dt: d\n"
      "   data: [ 1., 0., 3.2e+02, 0.,\n"
      "       1., 2.4e+02, 0., 0., 1. ]\n"
      "D: !!opencv-matrix {rows: 1, cols: 2, dt: d, data: [0.1, -0.2]}\n"
      "pi: 3.1415926535897931\n");
  ASSERT_TRUE(root.IsMap());
  EXPECT_EQ(root.Find("image_width")->scalar, "640");
  EXPECT_EQ(root.Find("image_width")->line, 3);
  EXPECT_EQ(root.Find("name")->scalar, "front camera");
  const YamlNode* K = root.Find("K");
  ASSERT_TRUE(K && K->IsMap());
  EXPECT_EQ(K->line, 5);
  EXPECT_EQ(K->Find("data")->line, 9);
  auto data = K->Find("data")->AsDoubles("t.yaml", "data");
  ASSERT_TRUE(data.ok()) << data.status().ToString();
  EXPECT_EQ(*data, (std::vector<double>{1, 0, 320, 0, 1, 240, 0, 0, 1}));
  EXPECT_EQ(root.Find("D")->Find("data")->line, 11);
  EXPECT_EQ(*root.Find("pi")->AsDouble("t.yaml", "pi"), 3.1415926535897931);  // exact round trip
  EXPECT_EQ(ParseError("%YAML:1.0\na: 1\nb: 2\na: 3\n").message(), "t.yaml:4: duplicate key 'a' (first at line 2)");
  const Status s = ParseError("%YAML:1.0\nx: !!opencv-matrix {rows: 3, cols");
  EXPECT_EQ(s.code(), StatusCode::kInvalidArgument);
  EXPECT_NE(s.message().find("t.yaml:2: "), std::string::npos) << s.message();
}

TEST(Yaml, MalformedInputNamesLineAndColumn) {
  const auto expect = [](const std::string& text, const std::string& needle) {
    const Status s = ParseError(text);
    EXPECT_EQ(s.code(), StatusCode::kInvalidArgument) << text;
    EXPECT_NE(s.message().find(needle), std::string::npos) << s.message();
  };
  expect("a: 1\nb: 2\na: 3\n", "t.yaml:3: duplicate key 'a' (first at line 1)");
  expect("a: {x: 1, x: 2}\n", "duplicate key 'x'");
  expect("a: [1, 2\nb: 3\n", "t.yaml:2:2: end of sequence flow not found");
  expect("a: {k: 1\n", "t.yaml:2:1: end of map flow not found");
  expect("a: 1\n- 2\n", "t.yaml:2:");
  expect("a: \"bad \\q escape\"\n", "unknown escape character");
  expect("a: *nothing\n", "t.yaml:1:");
  expect("? [1, 2]\n: v\n", "t.yaml:1: mapping keys must be scalars");
  // yaml-cpp resolves anchors and block scalars; an alias bomb is refused by size.
  const YamlNode r = Parse("a: &x [1, 2]\nb: *x\nc: |\n  two\n  lines\n");
  EXPECT_EQ(r.Find("b")->items.size(), 2u);
  EXPECT_EQ(r.Find("c")->scalar, "two\nlines\n");
  std::string bomb = "a0: &a0 [x, x, x, x, x, x, x, x, x, x]\n";
  for (char i = '1'; i <= '8'; ++i) {
    const std::string prev = std::string("*a") + static_cast<char>(i - 1);
    bomb.append("a").push_back(i);
    bomb.append(": &a").push_back(i);
    bomb.append(" [").append(prev);
    for (int k = 0; k < 9; ++k) bomb.append(", ").append(prev);
    bomb.append("]\n");
  }
  EXPECT_NE(ParseError(bomb).message().find("more than 1e6 YAML nodes"), std::string::npos);
}

TEST(Yaml, DeepNestingIsAnErrorNotACrash) {
  EXPECT_FALSE(ParseYaml("a: " + std::string(5000, '[') + std::string(5000, ']') + "\n", "t.yaml").ok());
  EXPECT_FALSE(ParseYaml("%YAML:1.0\na: " + std::string(5000, '[') + std::string(5000, ']') + "\n", "t.yaml").ok());
  std::string block;
  for (int i = 0; i < 300; ++i) block += std::string(static_cast<size_t>(i), ' ') + "k:\n";
  (void)ParseYaml(block, "t.yaml").ok();
}

TEST(Yaml, SurvivesGarbageAndTruncation) {
  const std::string good =
      "%YAML:1.0\ncamera_matrix: !!opencv-matrix\n   rows: 3\n   cols: 3\n   dt: d\n"
      "   data: [ 1., 0., 3., 0., 1., 2., 0., 0., 1. ]\nlist:\n  - {a: \"x\", b: [1, 2]}\n  - 'q'\n";
  ASSERT_TRUE(ParseYaml(good, "g").ok());
  for (const std::string& text : {good, good.substr(10)}) {  // through OpenCV, through yaml-cpp
    for (size_t cut = 0; cut < text.size(); ++cut) (void)ParseYaml(text.substr(0, cut), "g").ok();
    for (unsigned seed = 0; seed < 200; ++seed) {
      (void)ParseYaml(test::RandomBytes(200, seed), "r").ok();
      (void)ParseYaml(test::Mutate(text, 3, seed), "m").ok();
      (void)ParseYaml("%YAML:1.0\n" + test::RandomBytes(200, seed), "r").ok();
    }
  }
}

TEST(Yaml, ReadFile) {
  test::TempDir dir;
  test::WriteFile(dir / "a.yaml", "\xEF\xBB\xBFk: v\r\nl: [1, 2]\r\n");
  auto r = ReadYamlFile((dir / "a.yaml").string());
  ASSERT_TRUE(r.ok()) << r.status().ToString();
  EXPECT_EQ(r->Find("k")->scalar, "v");
  EXPECT_EQ(r->Find("l")->items.size(), 2u);
  EXPECT_EQ(ReadYamlFile((dir / "none.yaml").string()).status().code(), StatusCode::kNotFound);
  test::WriteFile(dir / "bad.yaml", "a: [\n");
  EXPECT_NE(ReadYamlFile((dir / "bad.yaml").string()).status().message().find("bad.yaml:2:"), std::string::npos);
}

}  // namespace
}  // namespace vlma
