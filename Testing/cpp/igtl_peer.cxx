// A test peer built against the OpenIGTLink C++ library (Debian's libopenigtlink-dev 1.11):
// an independent implementation of the messages VCPP's robot link uses.
//
//   igtl_peer PORT
//
// Listens on PORT, serves one client. Every message it receives is unpacked by the library
// (CRC checked); what it decoded is printed on stdout, one line per message, and the same
// content is sent back re-packed by the library, with the device name prefixed "ECHO_".
// GET_STATUS is answered with STATUS "REPLY" (code 1, subcode 42, error name "OK_FROM_CXX").
// It ends when the client closes the connection.

#include <cstdio>
#include <cstring>
#include <string>

#include "igtlMessageHeader.h"
#include "igtlNDArrayMessage.h"
#include "igtlSensorMessage.h"
#include "igtlServerSocket.h"
#include "igtlStatusMessage.h"
#include "igtlStringMessage.h"
#include "igtlTransformMessage.h"

static std::string echo_name(const char* name) { return std::string("ECHO_") + std::string(name).substr(0, 14); }

template <class M>
static bool receive_body(igtl::Socket* sock, igtl::MessageHeader* header, typename M::Pointer& msg) {
  msg = M::New();
  msg->SetMessageHeader(header);
  msg->AllocatePack();
  if (msg->GetPackBodySize() > 0 && sock->Receive(msg->GetPackBodyPointer(), msg->GetPackBodySize()) <= 0) return false;
  int flags = msg->Unpack(1);
  if (!(flags & igtl::MessageHeader::UNPACK_BODY)) {
    std::printf("CRC_ERROR %s %s\n", header->GetDeviceType(), header->GetDeviceName());
    std::fflush(stdout);
    msg = nullptr;
  }
  return true;
}

int main(int argc, char** argv) {
  if (argc != 2) {
    std::fprintf(stderr, "usage: igtl_peer PORT\n");
    return 2;
  }
  igtl::ServerSocket::Pointer server = igtl::ServerSocket::New();
  if (server->CreateServer(std::atoi(argv[1])) < 0) {
    std::fprintf(stderr, "cannot listen on port %s\n", argv[1]);
    return 1;
  }
  std::printf("LISTENING\n");
  std::fflush(stdout);
  igtl::Socket::Pointer sock;
  while (!sock) sock = server->WaitForConnection(1000);

  igtl::MessageHeader::Pointer header = igtl::MessageHeader::New();
  while (true) {
    header->InitPack();
    int r = sock->Receive(header->GetPackPointer(), header->GetPackSize());
    if (r <= 0 || r != header->GetPackSize()) break;
    header->Unpack();
    std::string type = header->GetDeviceType();
    const char* name = header->GetDeviceName();
    if (type == "STRING") {
      igtl::StringMessage::Pointer m;
      if (!receive_body<igtl::StringMessage>(sock, header, m)) break;
      if (!m) continue;
      std::printf("STRING %s %u %s\n", name, (unsigned)m->GetEncoding(), m->GetString());
      igtl::StringMessage::Pointer out = igtl::StringMessage::New();
      out->SetDeviceName(echo_name(name).c_str());
      out->SetEncoding(m->GetEncoding());
      out->SetString(m->GetString());
      out->Pack();
      sock->Send(out->GetPackPointer(), out->GetPackSize());
    } else if (type == "STATUS") {
      igtl::StatusMessage::Pointer m;
      if (!receive_body<igtl::StatusMessage>(sock, header, m)) break;
      if (!m) continue;
      std::printf("STATUS %s %d %lld %s %s\n", name, m->GetCode(), (long long)m->GetSubCode(), m->GetErrorName(),
                  m->GetStatusString());
      igtl::StatusMessage::Pointer out = igtl::StatusMessage::New();
      out->SetDeviceName(echo_name(name).c_str());
      out->SetCode(m->GetCode());
      out->SetSubCode(m->GetSubCode());
      out->SetErrorName(m->GetErrorName());
      out->SetStatusString(m->GetStatusString());
      out->Pack();
      sock->Send(out->GetPackPointer(), out->GetPackSize());
    } else if (type == "TRANSFORM") {
      igtl::TransformMessage::Pointer m;
      if (!receive_body<igtl::TransformMessage>(sock, header, m)) break;
      if (!m) continue;
      igtl::Matrix4x4 mat;
      m->GetMatrix(mat);
      std::printf("TRANSFORM %s", name);
      for (int i = 0; i < 3; i++)
        for (int j = 0; j < 4; j++) std::printf(" %.6f", mat[i][j]);
      std::printf("\n");
      igtl::TransformMessage::Pointer out = igtl::TransformMessage::New();
      out->SetDeviceName(echo_name(name).c_str());
      out->SetMatrix(mat);
      out->Pack();
      sock->Send(out->GetPackPointer(), out->GetPackSize());
    } else if (type == "NDARRAY") {
      igtl::NDArrayMessage::Pointer m;
      if (!receive_body<igtl::NDArrayMessage>(sock, header, m)) break;
      if (!m) continue;
      igtl::ArrayBase* a = m->GetArray();
      // the element count is protected in 1.11: from the raw size and the element type
      igtlUint64 n = (a && m->GetType() == igtl::NDArrayMessage::TYPE_FLOAT64) ? a->GetRawArraySize() / 8 : 0;
      std::printf("NDARRAY %s %d %llu", name, m->GetType(), (unsigned long long)n);
      if (n) {
        igtlFloat64* v = static_cast<igtlFloat64*>(a->GetRawArray());
        for (igtlUint64 i = 0; i < n; i++) std::printf(" %.9g", v[i]);
      }
      std::printf("\n");
      if (a && m->GetType() == igtl::NDArrayMessage::TYPE_FLOAT64) {
        igtl::Array<igtlFloat64> copy;
        copy.SetSize(a->GetSize());
        std::memcpy(copy.GetRawArray(), a->GetRawArray(), a->GetRawArraySize());
        igtl::NDArrayMessage::Pointer out = igtl::NDArrayMessage::New();
        out->SetDeviceName(echo_name(name).c_str());
        out->SetArray(igtl::NDArrayMessage::TYPE_FLOAT64, &copy);
        out->Pack();
        sock->Send(out->GetPackPointer(), out->GetPackSize());
      }
    } else if (type == "SENSOR") {
      igtl::SensorMessage::Pointer m;
      if (!receive_body<igtl::SensorMessage>(sock, header, m)) break;
      if (!m) continue;
      std::printf("SENSOR %s %u", name, m->GetLength());
      for (unsigned i = 0; i < m->GetLength(); i++) std::printf(" %.9g", m->GetValue(i));
      std::printf("\n");
      igtl::SensorMessage::Pointer out = igtl::SensorMessage::New();
      out->SetDeviceName(echo_name(name).c_str());
      out->SetLength(m->GetLength());
      for (unsigned i = 0; i < m->GetLength(); i++) out->SetValue(i, m->GetValue(i));
      out->Pack();
      sock->Send(out->GetPackPointer(), out->GetPackSize());
    } else if (type == "GET_STATUS" || type == "GET_SENSOR") {
      if (header->GetBodySizeToRead() > 0) sock->Skip(header->GetBodySizeToRead(), 0);
      std::printf("%s %s\n", type.c_str(), name);
      igtl::StatusMessage::Pointer out = igtl::StatusMessage::New();
      out->SetDeviceName("REPLY");
      out->SetCode(1);
      out->SetSubCode(42);
      out->SetErrorName("OK_FROM_CXX");
      out->SetStatusString(type.c_str());
      out->Pack();
      sock->Send(out->GetPackPointer(), out->GetPackSize());
    } else {
      sock->Skip(header->GetBodySizeToRead(), 0);
      std::printf("SKIPPED %s %s\n", type.c_str(), name);
    }
    std::fflush(stdout);
  }
  std::printf("CLOSED\n");
  return 0;
}
