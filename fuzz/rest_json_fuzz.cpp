// The REST gateway's request parsing (server/rest_internal.h): an HTTP request's path
// variable, query string and JSON body into the request message of an AlignmentService
// method. The first byte picks the method; the rest is "<path value>?<query>\n<body>".
#include <google/protobuf/descriptor.h>
#include <google/protobuf/message.h>

#include <cstdint>
#include <memory>
#include <string>
#include <utility>
#include <vector>

#include "server/rest_gateway.h"
#include "server/rest_internal.h"
#include "vlma/v1/vlma.pb.h"

namespace pb = google::protobuf;

extern "C" int LLVMFuzzerTestOneInput(const std::uint8_t* data, std::size_t size) {
  using namespace vlma::server;
  if (size == 0) return 0;
  static const pb::ServiceDescriptor* service =
      vlma::v1::Asset::descriptor()->file()->FindServiceByName("AlignmentService");
  if (service == nullptr || service->method_count() == 0) return 0;
  const pb::MethodDescriptor* method = service->method(data[0] % service->method_count());
  const std::unique_ptr<pb::Message> request(
      pb::MessageFactory::generated_factory()->GetPrototype(method->input_type())->New());

  const std::string text(reinterpret_cast<const char*>(data + 1), size - 1);
  const std::size_t newline = text.find('\n');
  const std::string line = text.substr(0, newline);
  const std::string body = newline == std::string::npos ? std::string() : text.substr(newline + 1);
  const std::size_t question = line.find('?');
  const std::string path_value = line.substr(0, question);
  const std::string query = question == std::string::npos ? std::string() : line.substr(question + 1);

  std::vector<std::pair<std::string, std::string>> bindings;
  const pb::Descriptor* input = method->input_type();
  if (input->field_count() > 0) {
    const auto decoded = PercentDecode(path_value, /*plus_is_space=*/false);
    if (decoded.ok()) bindings.emplace_back(input->field(0)->name(), *decoded);
  }
  const bool body_star = (data[0] & 0x80) != 0;
  (void)rest_internal::ApplyPath(bindings, query, body_star ? "*" : "", request.get());
  (void)rest_internal::ApplyBody("*", nullptr, body, request.get());
  return 0;
}
