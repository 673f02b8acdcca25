// A BRP navigation built against the OpenIGTLink C++ library (Debian's libopenigtlink-dev 1.11):
// the normal-operation scenario of the BRP protocol, every answer checked as it arrives.
//
//   brp_navigation PORT X Y Z
//
// Connects to a robot on 127.0.0.1:PORT, registers it with the identity, sends one target at
// (X, Y, Z) mm, moves there, polls GET_STATUS CURRENT_STATUS and GET_TRANS CURRENT_POSITION, and
// stops. Prints "OK" and exits 0 when every message was the expected one; otherwise prints
// "FAIL step: what" and exits 1. Written from the protocol for VCPP's tests.

#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <string>

#include "igtlClientSocket.h"
#include "igtlMessageHeader.h"
#include "igtlStatusMessage.h"
#include "igtlStringMessage.h"
#include "igtlTransformMessage.h"

static igtl::ClientSocket::Pointer sock;
static igtl::MessageHeader::Pointer header;

static int fail(const char* step, const std::string& what) {
  std::printf("FAIL %s: %s\n", step, what.c_str());
  return 1;
}

static bool next_header(int timeout_ms) {
  sock->SetTimeout(timeout_ms);
  header->InitPack();
  int r = sock->Receive(header->GetPackPointer(), header->GetPackSize());
  if (r != header->GetPackSize()) return false;
  header->Unpack();
  return true;
}

static std::string got() { return std::string(header->GetDeviceType()) + " " + header->GetDeviceName(); }

static bool is(const char* type, const char* name) {
  return std::strcmp(header->GetDeviceType(), type) == 0 && std::strcmp(header->GetDeviceName(), name) == 0;
}

template <class M>
static typename M::Pointer body() {
  typename M::Pointer m = M::New();
  m->SetMessageHeader(header);
  m->AllocatePack();
  if (m->GetPackBodySize() > 0) sock->Receive(m->GetPackBodyPointer(), m->GetPackBodySize());
  if (!(m->Unpack(1) & igtl::MessageHeader::UNPACK_BODY)) return typename M::Pointer();
  return m;
}

static bool expect_string(const char* name, const char* text) {
  if (!next_header(5000) || !is("STRING", name)) return false;
  igtl::StringMessage::Pointer m = body<igtl::StringMessage>();
  return m && m->GetEncoding() == 3 && std::strcmp(m->GetString(), text) == 0;
}

static bool expect_status(const char* name, int code, const char* error_name = nullptr) {
  if (!next_header(5000) || !is("STATUS", name)) return false;
  igtl::StatusMessage::Pointer m = body<igtl::StatusMessage>();
  return m && m->GetCode() == code && (!error_name || std::strcmp(m->GetErrorName(), error_name) == 0);
}

static bool expect_transform(const char* name, igtl::Matrix4x4* out = nullptr) {
  if (!next_header(5000) || !is("TRANSFORM", name)) return false;
  igtl::TransformMessage::Pointer m = body<igtl::TransformMessage>();
  if (!m) return false;
  if (out) m->GetMatrix(*out);
  return true;
}

static void send_string(const char* name, const char* text) {
  igtl::StringMessage::Pointer m = igtl::StringMessage::New();
  m->SetDeviceName(name);
  m->SetString(text);
  m->Pack();
  sock->Send(m->GetPackPointer(), m->GetPackSize());
}

static void send_transform(const char* name, igtl::Matrix4x4& matrix) {
  igtl::TransformMessage::Pointer m = igtl::TransformMessage::New();
  m->SetDeviceName(name);
  m->SetMatrix(matrix);
  m->Pack();
  sock->Send(m->GetPackPointer(), m->GetPackSize());
}

// CMD_<id> -> ACK_<id>, CURRENT_STATUS naming the phase
static bool command(const char* id, const char* phase) {
  send_string((std::string("CMD_") + id).c_str(), phase);
  return expect_string((std::string("ACK_") + id).c_str(), phase) && expect_status("CURRENT_STATUS", 1, phase);
}

int main(int argc, char** argv) {
  if (argc != 5) {
    std::fprintf(stderr, "usage: brp_navigation PORT X Y Z\n");
    return 2;
  }
  sock = igtl::ClientSocket::New();
  header = igtl::MessageHeader::New();
  if (sock->ConnectToServer("127.0.0.1", std::atoi(argv[1])) != 0) return fail("connect", "no robot");

  if (!command("0001", "START_UP") || !expect_status("START_UP", 1)) return fail("START_UP", got());
  if (!command("0002", "PLANNING")) return fail("PLANNING", got());
  if (!command("0003", "CALIBRATION")) return fail("CALIBRATION", got());
  igtl::Matrix4x4 identity;
  igtl::IdentityMatrix(identity);
  send_transform("CLB_0004", identity);
  if (!expect_transform("ACK_0004") || !expect_status("CALIBRATION", 1)) return fail("CLB", got());
  if (!command("0005", "TARGETING") || !expect_status("TARGETING", 1)) return fail("TARGETING", got());

  igtl::Matrix4x4 target;
  igtl::IdentityMatrix(target);
  for (int i = 0; i < 3; i++) target[i][3] = static_cast<float>(std::atof(argv[2 + i]));
  send_transform("TGT_0006", target);
  igtl::Matrix4x4 echoed;
  if (!expect_transform("ACK_0006", &echoed) || std::fabs(echoed[2][3] - target[2][3]) > 1e-4)
    return fail("TGT ACK", got());
  if (!expect_status("TARGET", 1) || !expect_transform("TARGET")) return fail("TARGET", got());

  if (!command("0007", "MOVE_TO_TARGET")) return fail("MOVE_TO_TARGET", got());
  int updates = 0;
  while (true) {
    if (!next_header(10000)) return fail("moving", "timeout");
    if (!is("TRANSFORM", "CURRENT_POSITION")) break;
    body<igtl::TransformMessage>();
    updates++;
  }
  igtl::StatusMessage::Pointer arrived = is("STATUS", "MOVE_TO_TARGET") ? body<igtl::StatusMessage>() : nullptr;
  if (!arrived || arrived->GetCode() != 1) return fail("arrival", got());
  igtl::Matrix4x4 at;
  if (!expect_transform("CURRENT_POSITION", &at)) return fail("arrival position", got());
  for (int i = 0; i < 3; i++)
    if (std::fabs(at[i][3] - target[i][3]) > 1e-3) return fail("arrival position", "not at the target");

  // polls a navigation makes: the phase and the position
  igtl::GetStatusMessage::Pointer gs = igtl::GetStatusMessage::New();
  gs->SetDeviceName("CURRENT_STATUS");
  gs->Pack();
  sock->Send(gs->GetPackPointer(), gs->GetPackSize());
  if (!expect_status("MOVE_TO_TARGET", 1)) return fail("GET_STATUS", got());
  igtl::GetTransformMessage::Pointer gt = igtl::GetTransformMessage::New();
  gt->SetDeviceName("CURRENT_POSITION");
  gt->Pack();
  sock->Send(gt->GetPackPointer(), gt->GetPackSize());
  if (!expect_transform("CURRENT_POSITION")) return fail("GET_TRANS", got());

  if (!command("0008", "STOP") || !expect_status("STOP", 1)) return fail("STOP", got());
  sock->CloseSocket();
  std::printf("OK %d updates\n", updates);
  return 0;
}
